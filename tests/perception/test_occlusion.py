"""The arm's silhouette (``perception/occlusion.py``) and what a look says of a target
(``lookout.Look.check``), as plain functions."""

from __future__ import annotations

import math

import pytest

from harvestd.config import HarvestdConfig
from harvestd.config.overrides import with_overrides
from harvestd.control.kinematics import ArmModel
from harvestd.lookout import Look
from harvestd.perception.occlusion import ArmSilhouette, arm_silhouette, segment_distance
from harvestd.planner import Sighting, Target, mouth_target, target_for

CONFIG = with_overrides(HarvestdConfig(), {"marker": {"fitted": False}})
MODEL = ArmModel.from_config(CONFIG.arm)
APPLE = (1.00, 0.02, 0.12)  # the arm's apple in these tests


def test_segment_distance_in_the_cases_a_closest_pair_can_fall_in() -> None:
    assert segment_distance((0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0)) == pytest.approx(1.0)
    # Crossing, one above the other.
    assert segment_distance((-1, 0, 0), (1, 0, 0), (0, -1, 2), (0, 1, 2)) == pytest.approx(2.0)
    # The nearest points at the ends.
    assert segment_distance((0, 0, 0), (1, 0, 0), (3, 4, 0), (3, 9, 0)) == pytest.approx(
        math.hypot(2.0, 4.0)
    )
    # A point against a segment, and two points.
    assert segment_distance((0.5, 2, 0), (0.5, 2, 0), (0, 0, 0), (1, 0, 0)) == pytest.approx(2.0)
    assert segment_distance((0, 0, 0), (0, 0, 0), (0, 3, 4), (0, 3, 4)) == pytest.approx(5.0)


def _arm_at(centre: tuple[float, float, float]) -> ArmSilhouette:
    found = mouth_target(MODEL, centre, 0.04, 0.0)
    assert not isinstance(found, str)
    return arm_silhouette(CONFIG, MODEL.links, found.joints)


def test_the_arm_hides_what_is_behind_its_tube_and_the_apple_it_holds_not_what_is_clear() -> None:
    arm = _arm_at(APPLE)
    tube = arm.parts[0]  # pivot to mouth
    camera = arm.camera_m
    # The apple on the mouth, and a point on the line of sight through the tube's middle,
    # beyond it.
    assert arm.hides(APPLE, 0.04)
    middle = [(a + b) / 2.0 for a, b in zip(tube.a, tube.b, strict=True)]
    beyond = [c + 2.0 * (m - c) for c, m in zip(camera, middle, strict=True)]
    assert arm.hides((beyond[0], beyond[1], beyond[2]), 0.04)
    # Up and to the side of the arm, with the camera looking down over it: in clear view.
    assert not arm.hides((1.0, -0.2, 0.25), 0.04)


def _sighting(centre: tuple[float, float, float]) -> Sighting:
    return Sighting(centre, centre, 0.9, 0.04)


def _target(centre: tuple[float, float, float]) -> Target:
    found = target_for(CONFIG, MODEL, _sighting(centre))
    assert isinstance(found, Target)
    return found


def test_a_look_says_seen_moved_gone_or_hidden() -> None:
    rules, same = CONFIG.pick.lookout, CONFIG.planner.merge_distance_m
    arm = _arm_at(APPLE)
    target = _target((1.0, -0.2, 0.0))

    def check(target: Target, *sightings: Sighting) -> tuple[str, Sighting]:
        return Look(1.0, sightings, arm).check(target, rules.moved_m, same)

    assert check(target, _sighting((1.0, -0.195, 0.0)))[0] == "seen"
    assert check(target, _sighting((1.0, -0.17, 0.0))) == ("moved", _sighting((1.0, -0.17, 0.0)))
    assert check(target, _sighting((1.0, 0.2, 0.25)))[0] == "gone"
    # Behind the tube, and not in the frame: the arm may hide it, so it is not gone.
    assert arm.hides((1.0, 0.1, -0.24), 0.04)
    assert check(_target((1.0, 0.1, -0.24)))[0] == "hidden"


def test_an_apple_seen_only_behind_the_arm_is_hidden_not_gone() -> None:
    """The look kept a sighting near the target apart, as behind the arm (its own estimate of
    the radius put it there), while the queue's estimate is just clear of the silhouette."""
    rules, same = CONFIG.pick.lookout, CONFIG.planner.merge_distance_m
    target = _target((1.0, 0.2, 0.25))
    look = Look(1.0, (), _arm_at(APPLE), behind=(_sighting((1.0, 0.21, 0.25)),))
    assert not look.arm.hides(target.sighting.centre_base_m, target.sighting.radius_m)
    assert look.check(target, rules.moved_m, same)[0] == "hidden"
    assert Look(1.0, (), look.arm).check(target, rules.moved_m, same)[0] == "gone"
