"""``harvestd ik X Y Z`` and ``harvestd fk PAN_DEG TILT_DEG PRISMATIC_M``."""

from __future__ import annotations

import argparse
import math
from typing import Any

from harvestd.cli.common import (
    EXIT_OK,
    EXIT_UNREACHABLE,
    add_config_option,
    add_json_option,
    config_from,
    fail,
    finite_float,
    print_json,
)
from harvestd.control.kinematics import ArmModel, Joints, Point, check_limits, forward, solve
from harvestd.errors import UnreachableError


def register(sub: Any) -> None:
    ik: argparse.ArgumentParser = sub.add_parser(
        "ik",
        help="joints that reach a base-frame point",
        description="Inverse kinematics (eq. 2): the pan, tilt and carriage that put the tube "
        "mouth at X Y Z (metres, base frame: x forward, y left, z up). Exit 3 with the joint, "
        "the value and the limit if the point is out of reach.",
    )
    for axis, way in (("x", "forward"), ("y", "left"), ("z", "up")):
        ik.add_argument(axis, type=finite_float, metavar=f"{axis.upper()}_M", help=f"{way}, m")
    add_config_option(ik)
    add_json_option(ik)
    ik.set_defaults(func=_ik)

    fk: argparse.ArgumentParser = sub.add_parser(
        "fk",
        help="tube-mouth point for joint values",
        description="Forward kinematics (eq. 1): the base-frame point of the tube mouth. Exit 3 "
        "with the joint, the value and the limit for a joint outside its limits, unless "
        "--no-limits.",
    )
    fk.add_argument("pan_deg", type=finite_float, metavar="PAN_DEG", help="pan, degrees")
    fk.add_argument("tilt_deg", type=finite_float, metavar="TILT_DEG", help="tilt, degrees")
    fk.add_argument(
        "prismatic_m", type=finite_float, metavar="PRISMATIC_M", help="carriage, metres"
    )
    fk.add_argument(
        "--no-limits", action="store_true", help="compute for joints outside their limits too"
    )
    add_config_option(fk)
    add_json_option(fk)
    fk.set_defaults(func=_fk)


def _ik(args: argparse.Namespace) -> int:
    model = ArmModel.from_config(config_from(args).arm)
    try:
        q = solve(model, Point(args.x, args.y, args.z))
    except UnreachableError as exc:
        return fail("ik", f"unreachable: {exc}", EXIT_UNREACHABLE)
    result = {
        "pan_deg": math.degrees(q.pan_rad),
        "tilt_deg": math.degrees(q.tilt_rad),
        "prismatic_m": q.prismatic_m,
    }
    if args.json:
        print_json(result)
    else:
        print(
            f"pan {result['pan_deg']:.3f} deg  tilt {result['tilt_deg']:.3f} deg  "
            f"prismatic {result['prismatic_m']:.4f} m"
        )
    return EXIT_OK


def _fk(args: argparse.Namespace) -> int:
    model = ArmModel.from_config(config_from(args).arm)
    q = Joints(math.radians(args.pan_deg), math.radians(args.tilt_deg), args.prismatic_m)
    if not args.no_limits:
        try:
            check_limits(model, q)
        except UnreachableError as exc:
            return fail("fk", f"outside the limits: {exc}", EXIT_UNREACHABLE)
    p = forward(model.links, q)
    result = {"x_m": p.x_m, "y_m": p.y_m, "z_m": p.z_m}
    if args.json:
        print_json(result)
    else:
        print(f"x {p.x_m:.4f} m  y {p.y_m:.4f} m  z {p.z_m:.4f} m")
    return EXIT_OK
