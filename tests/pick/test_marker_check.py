"""The marker check on the simulated robot (``pick.measure``, ``PickSession.measure``): the
tube mouth by the camera, beside the counters' and the plant's."""

from __future__ import annotations

import math

import pytest

from harvestd import clock
from harvestd.errors import FaultKind, NotReady
from harvestd.measure import TubeMeasurement
from harvestd.records import PickRecord
from tests.pick.pickrig import config_from, rig

# A calibrated camera (no seeded extrinsics error): these check the measurement, not the
# calibration (tests/calibration does that).
SEED = "sim:\n  seed: 3\n  disturbances:\n    camera_extrinsics: false\n"
CHECK = SEED + "pick:\n  measure: check\n"
# The home check off: the check after the approach is the one under test.
LOST = (
    CHECK.replace(
        "sim:\n  seed: 3\n", "sim:\n  seed: 3\n  faults: [{name: lost-steps, fraction: 0.05}]\n"
    )
    + "  marker_check:\n    home_check: false\n"
)


def harvest(yaml_text: str, picks: int) -> tuple[list[PickRecord], str, bool]:
    async def main() -> tuple[list[PickRecord], str, bool]:
        async with rig(config_from(yaml_text), truth=True) as r:
            records = (await r.session.harvest(picks)).records
            return records, r.session.state, r.session.reference_lost is not None

    return clock.run(main(), realtime=False)


def test_measure_at_rest_agrees_with_the_counters_and_the_plant() -> None:
    async def main() -> TubeMeasurement:
        async with rig(config_from(SEED), truth=True) as r:
            await r.session.home()
            return await r.session.measure()

    m = clock.run(main(), realtime=False)
    assert m.seen == m.frames == 3
    assert m.true_m is not None
    assert math.dist(m.by_marker_m, m.true_m) < 0.002
    assert m.difference.total_m < 0.003


def test_measure_is_refused_when_not_idle_or_no_marker_is_fitted() -> None:
    async def main(yaml_text: str, home: bool) -> str:
        async with rig(config_from(yaml_text)) as r:
            if home:
                await r.session.home()
            with pytest.raises(NotReady) as refused:
                await r.session.measure()
            return str(refused.value)

    assert "unhomed" in clock.run(main(SEED, False), realtime=False)
    unfitted = SEED + "marker:\n  fitted: false\n"
    assert "no marker is fitted" in clock.run(main(unfitted, True), realtime=False)


def test_each_pick_records_the_error_the_marker_measured() -> None:
    records, state, _ = harvest(CHECK, 5)
    assert state == "idle"
    measured = [r for r in records if r.marker_error is not None]
    assert len(measured) >= 3
    for r in measured:
        assert r.true_error is not None
        assert abs(r.marker_error.total_m - r.true_error.total_m) < 0.004
        assert r.phases_s["marker"] > 0.0


def test_lost_steps_are_caught_by_the_marker_before_the_next_pick() -> None:
    records, state, reference_lost = harvest(LOST, 8)
    assert state == "faulted"
    assert reference_lost  # home must be declared again
    last = records[-1]
    assert last.fault_kind == str(FaultKind.MARKER_MISMATCH)
    assert last.marker_error is not None
    assert "detach" not in last.phases_s  # caught after the approach, before the detach
    assert all(r.outcome == "picked" for r in records[:-1])


def test_a_correction_beyond_its_limit_is_a_fault_not_a_move() -> None:
    yaml_text = SEED + "pick:\n  measure: correct\n  marker_check:\n    max_correction_m: 0.0001\n"
    records, state, reference_lost = harvest(yaml_text, 3)
    assert state == "faulted"
    assert not reference_lost  # the counters agree with the marker: nothing was lost
    assert records[-1].fault_kind == str(FaultKind.MARKER_CORRECTION)
