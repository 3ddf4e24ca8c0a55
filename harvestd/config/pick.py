"""The pick cycle: detaching with the vacuum, releasing, the harvest loop and phase timeouts."""

from __future__ import annotations

from typing import Literal, Self

from pydantic import Field, field_validator, model_validator

from harvestd.config.base import Section


class DetachConfig(Section):
    """How the apple is taken off the tree once the tube mouth is on it."""

    mode: Literal["open_loop", "pressure"] = Field(
        "pressure",
        description="open_loop: vacuum for hold_s, then the return pulls (the paper's robot, "
        "which had no pressure sensor); pressure: ends when the pressure shows the apple off "
        "(needs pick.vacuum.pressure_sensor_fitted)",
    )
    hold_s: float = Field(
        1.0,
        gt=0.0,
        le=10.0,
        description="open_loop: vacuum time before the return (the paper's 1.0 s); pressure: "
        "the longest wait for the separation before the carriage pulls back",
    )
    seal_timeout_s: float = Field(
        0.6,
        gt=0.0,
        le=10.0,
        description="pressure: wait for a seal, from the vacuum going on (it builds, and draws "
        "the apple onto the mouth), but at least seal_least_s once the mouth is at the apple",
    )
    seal_least_s: float = Field(
        0.25,
        gt=0.0,
        le=10.0,
        description="pressure: the least wait for a seal once the mouth is at the apple, with "
        "the vacuum running since the approach (vacuum.on_from: approach): a seal made as the "
        "arm arrives reads seal_kpa within the hose's rise",
    )
    seal_kpa: float = Field(6.0, gt=0.0, le=50.0, description="pressure: vacuum that means sealed")
    pull_back_m: float = Field(0.08, gt=0.0, le=0.5, description="carriage travel while pulling")
    held_kpa: float = Field(4.0, gt=0.0, le=50.0, description="pressure: vacuum while holding")
    separation_dip_kpa: float = Field(
        1.5,
        gt=0.0,
        le=50.0,
        description="pressure: a reading this far below the highest since the vacuum went on "
        "is the dip of the apple jumping into the mouth (30x the simulated sensor's 0.05 kPa "
        "noise; the dip is 3-4 kPa)",
    )
    separation_rise_kpa: float = Field(
        1.0,
        gt=0.0,
        le=50.0,
        description="pressure: after the dip, a rise this far above its lowest reading is the "
        "apple seated in the foam",
    )
    separation_hold_s: float = Field(
        0.02,
        ge=0.0,
        le=1.0,
        description="pressure: the rise must last this long, unbroken, to end the detach",
    )
    loss_judge_s: float = Field(
        0.3,
        gt=0.0,
        le=5.0,
        description="pressure: a held seal lost (below held_kpa), how long to watch the fall "
        "before calling it a slip: an open tube settles at its flow's level (~1 kPa), a vacuum "
        "that has stopped goes on down below vacuum.min_running_kpa (the fault vacuum_fail)",
    )
    retries: int = Field(1, ge=0, le=5, description="extra attempts after no_seal or slipped")


class VacuumConfig(Section):
    """The shop vacuum behind the tube."""

    safe_state: Literal["off", "on"] = Field("off", description="state on any fault or stop")
    pressure_sensor_fitted: bool = Field(
        True,
        description="a sensor reads the tube's vacuum (on the real robot: "
        "drivers.pressure_sensor, at the pulse board)",
    )
    min_running_kpa: float = Field(
        0.4,
        ge=0.0,
        le=20.0,
        description="with the vacuum on, less than this (an open tube reads ~1 kPa) means it "
        "is not running: a fault",
    )
    release_s: float = Field(
        0.3, gt=0.0, le=10.0, description="vacuum off: time for the apple to drop"
    )
    release_zone_m: float = Field(
        0.04,
        ge=0.0,
        le=0.2,
        description="hold_and_return: the vacuum goes off on the way home once the tube mouth, "
        "as measured (the carriage by its transducer), is within this of where it releases, so "
        "the apple drops in the last of the return instead of after it; keep it inside the "
        "catching zone at home (in the simulator, sim.vacuum.home_radius_m). 0, or no "
        "transducer: off once the arm is home (the paper's order)",
    )
    on_from: Literal["approach", "detach"] = Field(
        "approach",
        description="when the vacuum goes on for a pick: approach (as the arm sets off: the "
        "tube draws the apple onto the mouth as it arrives, and the seal forms while the arm "
        "settles); detach (the paper's order: on once the arm is at the apple, the seal then "
        "waiting for the vacuum to build). Through-tube release keeps it on between the picks "
        "of a queue either way",
    )


class PhaseTimeoutsConfig(Section):
    """Longest time each active state may take before it is a fault."""

    homing_s: float = Field(10.0, gt=0.0, le=120.0)
    detecting_s: float = Field(5.0, gt=0.0, le=120.0)
    planning_s: float = Field(2.0, gt=0.0, le=120.0)
    approaching_s: float = Field(10.0, gt=0.0, le=120.0)
    detaching_s: float = Field(10.0, gt=0.0, le=120.0)
    returning_s: float = Field(10.0, gt=0.0, le=120.0)
    releasing_s: float = Field(5.0, gt=0.0, le=120.0)
    calibrating_s: float = Field(
        20.0,
        gt=0.0,
        le=120.0,
        description="one calibration pose: the move, the rest and the frames (harvestd calibrate)",
    )
    transiting_s: float = Field(
        5.0, gt=0.0, le=120.0, description="release: tube: the carriage clearing, the tube clear"
    )


class MarkerCheckConfig(Section):
    """What a marker measurement takes and what it tolerates (``pick.measure``, ``harvestd
    measure``; docs/marker.md)."""

    frames: int = Field(
        3,
        ge=1,
        le=30,
        description="frames averaged per measurement (each frame's noise is its own)",
    )
    mismatch_limit_m: float = Field(
        0.008,
        gt=0.0,
        le=0.2,
        description="a tube mouth by the marker this far from the counters' is a fault "
        "(marker_mismatch: steps lost, or the camera moved); home must then be declared",
    )
    home_check: bool = Field(
        True,
        description="with a marker fitted: the marker at home, before each pick, against where "
        "it was when home was declared (same camera, same pose: calibration error cancels); "
        "off by more than home_limit_m is marker_mismatch",
    )
    home_limit_m: float = Field(
        0.002,
        gt=0.0,
        le=0.2,
        description="home check: the tube mouth at home this far (camera frame) from the "
        "declared home's is a fault (marker_mismatch: steps lost); home must then be declared",
    )
    max_correction_m: float = Field(
        0.015,
        gt=0.0,
        le=0.2,
        description="correct: a correction larger than this is a fault (marker_correction), "
        "not a move",
    )


class TubeConfig(Section):
    """Through-tube release (release: tube): the apple down the tube, the arm on to the next.

    After the detach the vacuum carries the apple down the tube to the bin while the carriage
    pulls the mouth clear of the canopy; the next approach starts from there. The pressure
    sensor watches the tube (``harvestd/tube.py``): at or above ``detach.seal_kpa`` something
    closes it (an apple at the mouth or in the tube), below ``detach.held_kpa`` it is clear."""

    clear_m: float = Field(
        0.10,
        gt=0.0,
        le=0.6,
        description="carriage pull-back from the apple after the detach (metres, toward the "
        "base): clear of the canopy, and past the stem's stretch to pull the apple off",
    )
    pull_lead_m: float = Field(
        0.05,
        ge=0.0,
        le=0.3,
        description="the pull clear sends the S2 this much further toward the base (metres, "
        "not past the stroke's end, with a transducer fitted): its speed falls with the "
        "distance to its goal, so it crosses the clear pose at speed instead of creeping into "
        "it; the next approach starts from wherever it then is (0: sent to the clear pose)",
    )
    open_drop_kpa: float = Field(
        1.5,
        gt=0.0,
        le=20.0,
        description="the tube is clear once its pressure, closed, has fallen this far below "
        "its highest reading since the end of a detach that saw the separation (kPa; the "
        "apple has left the tube's end and air flows), or is below detach.held_kpa: the fall "
        "is seen as it starts, not when the lagging pressure reaches the open level",
    )
    transit_timeout_s: float = Field(
        1.5,
        gt=0.0,
        le=30.0,
        description="from the detach's end: the tube still closed after this is a blocked "
        "tube (fault tube_blocked)",
    )


class LookoutConfig(Section):
    """Perception beside the motion (``harvestd/lookout.py``): a frame as each detach begins,
    detected while the arm moves on. The next queue comes from it when the last runs out, so no
    survey waits on the detector, and each target is checked against the newest such frame
    before its approach. The arm is in those frames; the apples it stands in front of (its
    silhouette from its known pose: the tube, an apple held at the mouth, the marker plate,
    each grown by ``margin_m``) are neither trusted nor checked there."""

    enabled: bool = Field(
        True,
        description="look as each detach begins (false: every queue from a survey at the "
        "arm's pose, the detector on the critical path)",
    )
    tube_radius_m: float = Field(0.03, gt=0.0, le=0.3, description="the tube's radius")
    apple_radius_m: float = Field(
        0.045, gt=0.0, le=0.2, description="the largest apple held at the mouth"
    )
    margin_m: float = Field(
        0.02, ge=0.0, le=0.3, description="the arm's silhouette grown by this, all round"
    )
    moved_m: float = Field(
        0.015,
        gt=0.0,
        le=0.5,
        description="a target's apple seen this far from where its queue had it has moved: "
        "the approach goes to where it is now (within planner.merge_distance_m it is the same "
        "apple; none there, it is gone and passed over)",
    )


class PickConfig(Section):
    """The harvest loop."""

    release: Literal["hold_and_return", "tube"] = Field(
        "hold_and_return",
        description="hold_and_return: hold the apple at the mouth and release it at home "
        "(paper); tube: the apple goes down the tube to the bin and the arm goes on to the next "
        "apple (needs the pressure sensor)",
    )
    tube: TubeConfig = TubeConfig()
    lookout: LookoutConfig = LookoutConfig()
    release_carriage: Literal["home", "stay"] = Field(
        "home",
        description="hold_and_return: home: return the whole arm home to release (paper); "
        "stay: pan and tilt go home and the carriage stays, for a bin that rides the carriage",
    )
    measure: Literal["off", "check", "correct"] = Field(
        "off",
        description="after each approach, before the detach: off; check: measure the tube "
        "mouth by the marker, record its error and fault on a mismatch with the counters; "
        "correct: check, then a final move by the marker's error (docs/marker.md)",
    )
    marker_check: MarkerCheckConfig = MarkerCheckConfig()

    @field_validator("measure", mode="before")
    @classmethod
    def _yaml_off(cls, value: object) -> object:
        return "off" if value is False else value  # YAML 1.1 reads a bare off as false

    detach: DetachConfig = DetachConfig()
    vacuum: VacuumConfig = VacuumConfig()
    timeouts: PhaseTimeoutsConfig = PhaseTimeoutsConfig()
    max_attempts_per_apple: int = Field(
        1,
        ge=1,
        le=10,
        description="failed picks (each with its detach retries) before an apple is left",
    )
    max_picks: int = Field(1000, ge=1, le=100000, description="a harvest stops after this many")

    @model_validator(mode="after")
    def _tube_is_watched(self) -> Self:
        if self.release == "tube" and not self.vacuum.pressure_sensor_fitted:
            raise ValueError(
                "release: tube needs vacuum.pressure_sensor_fitted: true (the pressure tells "
                "whether the apple went down the tube and whether the tube is clear)"
            )
        if self.release == "tube" and self.tube.transit_timeout_s >= self.timeouts.transiting_s:
            raise ValueError(
                f"tube.transit_timeout_s ({self.tube.transit_timeout_s}) must be below "
                f"timeouts.transiting_s ({self.timeouts.transiting_s}): a blocked tube is its "
                "own fault, not the state's time running out"
            )
        return self

    @model_validator(mode="after")
    def _pressure_needs_a_sensor(self) -> Self:
        if self.detach.mode == "pressure" and not self.vacuum.pressure_sensor_fitted:
            raise ValueError(
                "detach.mode pressure needs vacuum.pressure_sensor_fitted: true "
                "(or set detach.mode: open_loop)"
            )
        return self
