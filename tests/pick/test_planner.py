"""The planner: stand-off targets, rejections with reasons, duplicates, and the pick order."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from harvestd import clock
from harvestd.config import HarvestdConfig
from harvestd.config.sim import SceneConfig
from harvestd.control.kinematics import ArmModel, Joints, forward, tube_axis
from harvestd.drivers.sim.scene import generate_scene
from harvestd.planner import Sighting, move_time_s, plan
from tests.pick.pickrig import config_from, rig

CONFIG = HarvestdConfig()
MODEL = ArmModel.from_config(CONFIG.arm)
HOME = Joints(0.0, 0.0, 0.0)


def _home_after(q: Joints) -> Joints:
    return HOME


def _stay_after(q: Joints) -> Joints:
    return Joints(0.0, 0.0, q.prismatic_m)


def _sightings(seed: int, n: int = 40) -> list[Sighting]:
    scene = generate_scene(SceneConfig(apples=n), np.random.default_rng(seed))
    return [
        Sighting(tuple(a.rest_m), tuple(a.rest_m), 1.0 - 0.01 * i, a.radius_m)
        for i, a in enumerate(scene.apples)
    ]


def test_targets_stand_off_the_apple_along_the_tube() -> None:
    result = plan(CONFIG, _sightings(4), HOME, _home_after)
    assert result.queue
    for target in result.queue:
        centre = target.sighting.centre_base_m
        mouth = forward(MODEL.links, target.joints)
        distance = math.dist((mouth.x_m, mouth.y_m, mouth.z_m), centre)
        assert distance == pytest.approx(target.sighting.radius_m, abs=1e-6)
        axis = tube_axis(target.joints)
        ahead = [
            m + target.sighting.radius_m * a
            for m, a in zip((mouth.x_m, mouth.y_m, mouth.z_m), axis, strict=True)
        ]
        assert math.dist(ahead, centre) < 1e-3  # the tube points at the centre


def test_unreachable_apples_are_rejected_with_the_joint_and_limit() -> None:
    far = Sighting((0.9, 0.7, 0.0), (0.9, 0.7, 0.0), 0.9)
    high = Sighting((1.0, 0.1, 0.6), (1.0, 0.1, 0.6), 0.9)
    result = plan(CONFIG, [far, high], HOME, _home_after)
    assert result.queue == []
    reasons = sorted(r.reason for r in result.rejected)
    assert reasons[0].startswith("pan needs")
    assert "[-25.00, 25.00] deg" in reasons[0]
    assert reasons[1].startswith("tilt needs")


def test_duplicate_sightings_merge_keeping_the_best() -> None:
    a = Sighting((1.0, 0.10, 0.05), (1.0, 0.10, 0.05), 0.6)
    b = Sighting((1.0, 0.11, 0.05), (1.0, 0.11, 0.05), 0.9)
    c = Sighting((1.0, 0.25, 0.05), (1.0, 0.25, 0.05), 0.5)
    result = plan(CONFIG, [a, b, c], HOME, _home_after)
    assert sorted(t.sighting.score for t in result.queue) == [0.5, 0.9]


def _tour(queue: list[Joints], after: object) -> float:
    total, here = 0.0, HOME
    for q in queue:
        total += move_time_s(MODEL, here, q, CONFIG.planner.carriage_speed_m_s)
        here = after(q)  # type: ignore[operator]
    return total


def test_ordering_shortens_the_harvest_when_the_carriage_stays() -> None:
    sightings = _sightings(7)
    detected = plan(config_from("planner:\n  order: detection\n"), sightings, HOME, _stay_after)
    ordered = plan(CONFIG, sightings, HOME, _stay_after)
    as_detected = _tour([t.joints for t in detected.queue], _stay_after)
    shortest = _tour([t.joints for t in ordered.queue], _stay_after)
    assert len(ordered.queue) == len(detected.queue) >= 8
    # Pan and tilt go home between picks, so only the carriage's share can be saved: small.
    assert shortest < as_detected


def test_with_a_full_home_the_order_is_kept() -> None:
    sightings = _sightings(7)
    ordered = plan(CONFIG, sightings, HOME, _home_after)
    detected = plan(config_from("planner:\n  order: detection\n"), sightings, HOME, _home_after)
    assert [t.sighting for t in ordered.queue] == [t.sighting for t in detected.queue]


def test_the_ordered_harvest_is_faster_on_the_simulated_robot() -> None:
    def harvest_time(order: str) -> tuple[float, int]:
        config = config_from(
            f"planner:\n  order: {order}\npick:\n  release_carriage: stay\n"
            "sim:\n  seed: 5\n  scene:\n    apples: 24\n"
        )

        async def main() -> tuple[float, int]:
            async with rig(config) as r:
                loop = asyncio.get_running_loop()
                t0 = loop.time()
                summary = await r.session.harvest(8)
                return loop.time() - t0, summary.session.picked

        return clock.run(main(), realtime=False)

    shortest, picked_a = harvest_time("shortest")
    detection, picked_b = harvest_time("detection")
    assert picked_a >= 7
    assert picked_b >= 7
    assert shortest < detection


def _apple_for_mouth(q: Joints, radius_m: float = 0.04) -> Sighting:
    """An apple whose tube-mouth target (no stand-off) is at joints ``q``."""
    mouth = forward(MODEL.links, q)
    axis = tube_axis(q)
    centre = (
        mouth.x_m + radius_m * axis[0],
        mouth.y_m + radius_m * axis[1],
        mouth.z_m + radius_m * axis[2],
    )
    return Sighting(centre, centre, 0.9, radius_m)


@pytest.mark.parametrize(
    "q",
    [
        Joints(math.radians(24.0), 0.0, 0.3),
        Joints(math.radians(-24.0), math.radians(10.0), 0.3),
        Joints(0.0, math.radians(-24.5), 0.3),
        Joints(math.radians(5.0), 0.0, 0.60),
    ],
)
def test_an_apple_whose_mouth_is_within_the_limits_is_accepted_near_a_limit(q: Joints) -> None:
    # Its centre lies a radius beyond the mouth: further out than the limit allows.
    result = plan(CONFIG, [_apple_for_mouth(q)], HOME, _home_after)
    assert result.rejected == []
    (target,) = result.queue
    assert target.joints.pan_rad == pytest.approx(q.pan_rad, abs=1e-4)
    assert target.joints.tilt_rad == pytest.approx(q.tilt_rad, abs=1e-4)
    assert target.joints.prismatic_m == pytest.approx(q.prismatic_m, abs=1e-4)


@pytest.mark.parametrize(
    ("q", "reason"),
    [
        (Joints(math.radians(25.3), 0.0, 0.3), "pan needs 25.30"),
        (Joints(0.0, math.radians(-25.2), 0.3), "tilt needs -25.20"),
        (Joints(0.0, 0.0, 0.615), "prismatic needs 0.615"),
    ],
)
def test_an_apple_whose_mouth_is_beyond_a_limit_is_rejected_with_the_mouths_value(
    q: Joints, reason: str
) -> None:
    result = plan(CONFIG, [_apple_for_mouth(q)], HOME, _home_after)
    assert result.queue == []
    (rejected,) = result.rejected
    assert rejected.reason.startswith(reason), rejected.reason
