"""The true figures of a pick on the simulated robot (``harvestd.truth``): where the tube really
went, against what the robot believes (the measured approach error)."""

from __future__ import annotations

import math

from harvestd import clock
from harvestd.drivers import Robot
from harvestd.drivers.sim.truth import plant_truth
from harvestd.records import Miss, PickRecord
from harvestd.summary import summarize
from tests.pick.pickrig import config_from, rig

HARVEST = "sim:\n  seed: 3\n"
# The home check off (tests/pick/test_home_check.py has it on): what the counters alone see.
LOST_STEPS = (
    HARVEST
    + "  faults: [{name: lost-steps, fraction: 0.05}]\n"
    + "pick:\n  marker_check:\n    home_check: false\n"
)


def harvest(yaml_text: str, picks: int, *, truth: bool = True) -> list[PickRecord]:
    async def main() -> list[PickRecord]:
        async with rig(config_from(yaml_text), truth=truth) as r:
            return (await r.session.harvest(picks)).records

    return clock.run(main(), realtime=False)


def approached(records: list[PickRecord]) -> list[PickRecord]:
    return [r for r in records if r.approach_error_m is not None]


def consistent(miss: Miss) -> bool:
    """The parts make the whole: (y, z) and x are orthogonal."""
    return math.isclose(math.hypot(miss.yz_m, miss.x_m), miss.total_m, rel_tol=1e-9)


def test_a_harvest_has_true_figures_that_differ_from_the_measured_error() -> None:
    records = approached(harvest(HARVEST, 6))
    assert len(records) >= 5
    for r in records:
        assert r.true_error is not None
        assert r.tube_to_apple is not None
        assert consistent(r.true_error)
        assert consistent(r.tube_to_apple)
        assert r.true_error.total_m != r.approach_error_m  # belief and truth are two figures
    # Healthy plant: the arm really goes where it believes, within a few mm; the tube meets
    # the real apple within the tube's tolerance (the detection's error included).
    assert max(r.true_error.total_m for r in records if r.true_error) < 0.006
    assert max(r.tube_to_apple.total_m for r in records if r.tube_to_apple) < 0.02


def test_lost_steps_grow_the_true_error_while_the_measured_one_stays_small() -> None:
    records = approached(harvest(LOST_STEPS, 8))
    measured = [r.approach_error_m for r in records if r.approach_error_m is not None]
    true = [r.true_error for r in records if r.true_error is not None]
    assert len(true) == len(measured) >= 6
    # The counter counts the pulses the Uno sent: the ones the drives lost are invisible to it.
    assert max(measured) < 0.003
    assert max(t.total_m for t in true) > 0.008
    assert max(t.yz_m for t in true) > 0.008  # lost steps are pan's and tilt's
    summary = summarize(records)
    assert summary["true_error_mm"]["mean"] > 3.0 * summary["approach_error_mm"]["mean"]


def test_asking_the_plant_changes_nothing_and_repeats_exactly() -> None:
    with_truth = harvest(HARVEST, 3)
    again = harvest(HARVEST, 3)
    without = harvest(HARVEST, 3, truth=False)
    assert [(r.true_error, r.tube_to_apple) for r in with_truth] == [
        (r.true_error, r.tube_to_apple) for r in again
    ]
    assert [(r.outcome, r.approach_error_m, r.phases_s) for r in with_truth] == [
        (r.outcome, r.approach_error_m, r.phases_s) for r in without
    ]


def test_a_robot_without_truth_has_null_true_figures() -> None:
    records = harvest(HARVEST, 2, truth=False)
    assert records
    assert all(r.true_error is None and r.tube_to_apple is None for r in records)
    summary = summarize(records)
    assert summary["true_error_mm"] == {
        "mean": None,
        "p95": None,
        "max": None,
        "yz": {"mean": None, "p95": None, "max": None},
        "x": {"mean": None, "p95": None, "max": None},
    }
    assert summary["tube_to_apple_mm"]["mean"] is None
    assert summary["approach_error_mm"]["mean"] is not None


def test_only_a_simulated_robot_has_a_plant_truth() -> None:
    async def main() -> tuple[bool, bool]:
        async with rig(config_from()) as r:
            sim = r.robot
            bare = Robot(sim.servos, sim.counter, sim.prismatic, sim.vacuum, sim.camera)
            return plant_truth(sim) is not None, plant_truth(bare) is None

    assert clock.run(main(), realtime=False) == (True, True)
