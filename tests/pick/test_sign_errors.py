"""A sign error in the controller's kinematics or in the camera's extrinsics fails the simulated
harvest: the simulator's geometry is its own (``drivers/sim/geometry.py``), so it does not make
the same error and cancel it.

Each error is put in the product code as a bug would be: every module of the daemon that holds
the function gets the wrong one, the simulator's too if it held it (it does not).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import pytest

import harvestd.control.kinematics as kinematics
import harvestd.perception.geometry as camera_model
from harvestd import clock
from harvestd.config.camera import ExtrinsicsConfig
from harvestd.control.kinematics import Joints, Links
from harvestd.drivers.sim.scene import AppleState
from harvestd.drivers.sim.vacuum import approach_error
from harvestd.events import Event, PhaseEvent
from tests.pick.pickrig import config_from, rig

PICKS = 2
CAPTURE_M = config_from().sim.vacuum.capture_m


@dataclass
class Harvest:
    final_state: str
    faults: list[str]
    picked: int
    outcomes: list[str]
    believed_error_m: list[float]  # the controller's own measure at the end of each approach
    true_miss_m: list[float] = field(default_factory=list)  # the plant's, to the nearest apple
    seals: int = 0  # seals the plant's vacuum made


def _harvest(law: str = "lyapunov") -> Harvest:
    """A short harvest on the simulated robot (virtual time) under the pan/tilt control
    ``law``, with the plant's own measure of how far the tube mouth is from any apple at the end
    of every approach."""
    config = config_from(
        f"sim:\n  seed: 1\ncontrol:\n  law: {law}\npick:\n  detach:\n    retries: 0\n"
    )
    misses: list[float] = []

    async def main() -> Harvest:
        def on_event(event: Event) -> None:
            if isinstance(event, PhaseEvent) and (event.phase, event.status) == ("approach", "end"):
                world = r.robot.world
                world.advance_to(world.now_s)
                mouth, axis = world.tube_mouth_m(), world.tube_axis()
                misses.append(
                    min(
                        approach_error(tuple(mouth), axis, tuple(a.centre_m), a.radius_m)
                        for a in world.scene.apples
                        if a.state in (AppleState.ON_TREE, AppleState.HELD)
                    )
                )

        async with rig(config, on_event) as r:
            summary = await r.session.harvest(PICKS)
            records = summary.records
            return Harvest(
                r.session.state,
                [rec.fault for rec in records if rec.fault],
                summary.session.picked,
                [rec.outcome for rec in records],
                [rec.approach_error_m for rec in records if rec.approach_error_m is not None],
                misses,
                sum(e.kind == "seal" for e in r.robot.world.vacuum.events),
            )

    return clock.run(main(), realtime=False)


def _replace_everywhere(monkeypatch: pytest.MonkeyPatch, original: Any, wrong: Any) -> None:
    """Every harvestd module that holds ``original`` gets ``wrong`` instead."""
    held = 0
    for name, module in list(sys.modules.items()):
        if name == "harvestd" or name.startswith("harvestd."):
            for attr, value in list(vars(module).items()):
                if value is original:
                    monkeypatch.setattr(module, attr, wrong)
                    held += 1
    assert held, f"nothing holds {original!r}"


def _with_z_sign_flipped(monkeypatch: pytest.MonkeyPatch) -> None:
    """Eq. 1 with ``z = +d3 sin(theta) cos(phi) + d1``, and everything derived from it (eq. 2,
    the Jacobian, the tube's axis) consistent with that error: the controller's model is
    then self-consistent, only wrong about the arm. That is the tilt's sign reversed."""
    forward, forward_yz = kinematics.forward, kinematics.forward_yz
    inverse_yz, jacobian_yz = kinematics.inverse_yz, kinematics.jacobian_yz
    tube_axis = kinematics.tube_axis

    def mirrored(q: Joints) -> Joints:
        return Joints(q.pan_rad, -q.tilt_rad, q.prismatic_m)

    def wrong_inverse_yz(links: Links, y_m: float, z_m: float) -> tuple[float, float]:
        pan, tilt = inverse_yz(links, y_m, z_m)
        return pan, -tilt

    def wrong_jacobian_yz(
        links: Links, pan_rad: float, tilt_rad: float
    ) -> tuple[tuple[float, float], tuple[float, float]]:
        (a, b), (c, d) = jacobian_yz(links, pan_rad, -tilt_rad)
        return (a, -b), (c, -d)

    wrong: list[tuple[Callable[..., Any], Callable[..., Any]]] = [
        (forward, lambda links, q: forward(links, mirrored(q))),
        (forward_yz, lambda links, pan, tilt: forward_yz(links, pan, -tilt)),
        (inverse_yz, wrong_inverse_yz),
        (jacobian_yz, wrong_jacobian_yz),
        (tube_axis, lambda q: tube_axis(mirrored(q))),
    ]
    for original, replacement in wrong:
        _replace_everywhere(monkeypatch, original, replacement)
    # The flipped model really is eq. 1 with the z term's sign changed.
    links, q = kinematics.ArmModel.from_config(config_from().arm).links, Joints(0.2, 0.3, 0.1)
    p = kinematics.forward(links, q)
    d1, d3 = links.d1_m, links.d3_m
    assert p.z_m == pytest.approx(d3 * math.sin(q.tilt_rad) * math.cos(q.pan_rad) + d1)


def _with_camera_offset_sign_flipped(monkeypatch: pytest.MonkeyPatch) -> None:
    """The perception's camera pose with the sign of its lateral offset reversed: it believes
    the camera is on the other side of the carriage."""
    camera_to_base = camera_model.camera_to_base

    def wrong(extrinsics: ExtrinsicsConfig) -> camera_model.RigidTransform:
        return camera_to_base(extrinsics.model_copy(update={"y_m": -extrinsics.y_m}))

    _replace_everywhere(monkeypatch, camera_to_base, wrong)


@pytest.mark.parametrize("law", ["lyapunov", "position"])
def test_the_simulated_harvest_succeeds_with_the_right_geometry(law: str) -> None:
    run = _harvest(law)
    assert (run.final_state, run.picked, run.seals) == ("idle", PICKS, PICKS)
    assert len(run.true_miss_m) == PICKS
    assert max(run.true_miss_m) < CAPTURE_M


def test_a_sign_error_in_the_kinematics_misses_every_apple(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Joint-space positioning takes the wrong model at its word: the controller believes it
    arrived, and the plant's tube is centimetres from any apple."""
    _with_z_sign_flipped(monkeypatch)
    run = _harvest("position")
    assert (run.picked, run.seals) == (0, 0)
    assert len(run.outcomes) == PICKS
    assert max(run.believed_error_m) < CAPTURE_M
    assert len(run.true_miss_m) == PICKS
    assert min(run.true_miss_m) > 2 * CAPTURE_M


def test_a_sign_error_in_the_kinematics_faults_the_lyapunov_approach(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Eq. 8's decoupling expects dz/dtilt < 0 (its guard against the singularity): the wrong
    model's Jacobian has it positive, and the first approach faults."""
    _with_z_sign_flipped(monkeypatch)
    run = _harvest("lyapunov")
    assert (run.final_state, run.picked, run.outcomes) == ("faulted", 0, ["fault"])
    assert "near a singularity" in run.faults[0]


def test_a_sign_error_in_the_camera_offset_misses_every_apple(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Every apple is located 2 y_m = 18 cm to the side of where it hangs: each approach
    arrives where the controller aimed, and nothing is there."""
    _with_camera_offset_sign_flipped(monkeypatch)
    run = _harvest()
    assert (run.picked, run.seals) == (0, 0)
    assert len(run.outcomes) == PICKS
    assert max(run.believed_error_m) < CAPTURE_M
    assert len(run.true_miss_m) == PICKS
    assert min(run.true_miss_m) > 2 * CAPTURE_M
