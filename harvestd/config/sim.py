"""The simulated robot's parameters (docs/simulation.md says what each one models).

Every plant effect has a field here with a documented default. Angles are degrees in the YAML,
positions metres, times seconds, pressures kPa below ambient.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Self, get_args

from pydantic import Field, field_validator, model_validator

from harvestd.config.base import Section
from harvestd.config.camera import ExtrinsicsConfig


class SceneConfig(Section):
    """A seeded tree of apples in front of the arm (base frame, metres)."""

    apples: int = Field(14, ge=0, le=500, description="apples on one tree section")
    x_min_m: float = Field(0.80, ge=0.0, le=5.0, description="canopy face nearest the arm")
    x_max_m: float = Field(1.30, ge=0.0, le=5.0)
    y_min_m: float = Field(-0.30, ge=-5.0, le=5.0)
    y_max_m: float = Field(0.48, ge=-5.0, le=5.0)
    z_min_m: float = Field(-0.30, ge=-5.0, le=5.0)
    z_max_m: float = Field(0.42, ge=-5.0, le=5.0)
    radius_min_m: float = Field(0.035, gt=0.0, le=0.1)
    radius_max_m: float = Field(0.045, gt=0.0, le=0.1)
    min_spacing_m: float = Field(0.10, ge=0.0, le=1.0, description="centre-to-centre floor")
    sway_fraction: float = Field(
        0.0, ge=0.0, le=1.0, description="share of apples that sway (wind, the platform)"
    )
    sway_amplitude_m: float = Field(0.01, ge=0.0, le=0.2, description="peak sway of a swayer")
    sway_hz: float = Field(0.6, ge=0.0, le=10.0, description="pendulum frequency of the sway")
    stem_hold_median_s: float = Field(
        0.4,
        gt=0.0,
        le=30.0,
        description="vacuum time at full seal that breaks a median stem (lab tree; field: 0.9)",
    )
    stem_hold_sigma: float = Field(
        0.3, ge=0.0, le=3.0, description="log-normal spread of the stem strength (field: 0.5)"
    )

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        for lo, hi in (
            ("x_min_m", "x_max_m"),
            ("y_min_m", "y_max_m"),
            ("z_min_m", "z_max_m"),
            ("radius_min_m", "radius_max_m"),
        ):
            if getattr(self, lo) > getattr(self, hi):
                raise ValueError(
                    f"{lo} ({getattr(self, lo)}) must not exceed {hi} ({getattr(self, hi)})"
                )
        return self


class LinkSimConfig(Section):
    """Timing of the simulated USB-serial links (the watchdog, heartbeat and reply timeout are
    ``drivers.link``: the host configures the boards with them, simulated or real)."""

    command_latency_s: float = Field(
        0.003,
        ge=0.0,
        le=0.5,
        description="host write until the board acts on it (at least: with "
        "sim.disturbances.link_jitter, up to command_latency_spread_s more)",
    )
    command_latency_spread_s: float = Field(
        0.0015,
        ge=0.0,
        le=0.5,
        description="extra latency of each command, seeded, uniform in [0, this): the USB "
        "full-speed frame (1 ms) the write waits for and where in the Uno's loop pass (~0.5 ms) "
        "it lands; a command never acts before the one written ahead of it on its line",
    )
    read_latency_s: float = Field(
        0.0,
        ge=0.0,
        le=0.5,
        description="request until the reply is back at the host; 0: the boards stream "
        "their readings and a read returns the newest at once",
    )


class ServoSimConfig(Section):
    """Pulse generation on the Uno, the ClearPath following it, the gearbox after it."""

    pulse_timers: Literal["uno", "one_timer"] = Field(
        "uno",
        description="uno: as the firmware, pan on Timer1 (16-bit) and tilt on Timer2 (8-bit), "
        "prescalers switched; one_timer: both on one timer_bits timer at timer_prescaler",
    )
    timer_hz: float = Field(16.0e6, gt=0.0, le=1.0e9, description="the Uno's clock (one_timer)")
    timer_prescaler: int = Field(8, ge=1, le=1024, description="pulse timer prescaler (one_timer)")
    timer_bits: int = Field(16, ge=8, le=32, description="pulse timer width (one_timer)")
    max_rate_hz: float = Field(50000.0, gt=0.0, le=500000.0, description="fastest pulse train")
    follow_lag_s: float = Field(
        0.012, gt=0.0, le=1.0, description="ClearPath's lag behind the pulse position"
    )
    shaft_accel_limit_rev_s2: float = Field(
        2000.0, gt=0.0, le=100000.0, description="motor acceleration limit (torque, inertia)"
    )
    shaft_speed_limit_rpm: float = Field(4000.0, gt=0.0, le=10000.0, description="motor speed")
    pan_backlash_deg: float = Field(
        0.10, ge=0.0, le=5.0, description="pan gearbox backlash, joint side"
    )
    tilt_backlash_deg: float = Field(
        0.20, ge=0.0, le=5.0, description="tilt worm gearbox backlash, joint side"
    )


class CarriageSimConfig(Section):
    """The pneumatic carriage on the S2 valve and its BTL6 transducer."""

    max_speed_m_s: float = Field(1.0, gt=0.0, le=10.0, description="flow-limited speed")
    max_accel_m_s2: float = Field(6.0, gt=0.0, le=100.0, description="force-limited accel")
    s2_gain_per_s: float = Field(
        8.0, gt=0.0, le=200.0, description="S2 set-point loop: speed per metre of error"
    )
    s2_deadband_m: float = Field(
        0.003, ge=0.0, le=0.05, description="S2 closes the valve within this of its goal"
    )
    s2_overrun_m: float = Field(
        0.008,
        ge=0.0,
        le=0.1,
        description="the S2's overrun past its set-point, in the direction of travel, that "
        "does not depend on speed (spool overlap, seal friction at the stop)",
    )
    s2_overrun_per_speed_s: float = Field(
        0.005,
        ge=0.0,
        le=0.5,
        description="overrun per m/s of the leg's peak speed (the exhaust side's air "
        "cushion: the carriage's momentum compresses it past the goal); the peak speed is "
        "min(max_speed_m_s, sqrt(max_accel_m_s2 x travel)), so the overrun grows with travel "
        "and saturates beyond ~0.17 m",
    )
    s2_overrun_spread_m: float = Field(
        0.0015, ge=0.0, le=0.05, description="uniform spread of the overrun per move"
    )
    null_v: float = Field(5.0, ge=-10.0, le=10.0, description="valve voltage that holds")
    volts_deadband_v: float = Field(0.25, ge=0.0, le=5.0, description="no flow within this")
    speed_per_volt_m_s: float = Field(
        0.25, gt=0.0, le=10.0, description="speed per volt beyond the dead band"
    )
    transducer_noise_m: float = Field(0.0002, ge=0.0, le=0.01, description="BTL6 noise, 1 sigma")
    transducer_resolution_m: float = Field(
        0.0006, ge=0.0, le=0.01, description="reading step (10-bit ADC over the stroke)"
    )
    air_loss_sag_m_s: float = Field(
        -0.02, ge=-1.0, le=1.0, description="drift without air (negative: toward the base)"
    )


class SchedulerSimConfig(Section):
    """The simulated OS scheduler: how late a timer wakes its task on virtual time (a seeded
    draw per timer). Lateness = ``floor_s`` + an exponential of mean ``mean_s`` + with
    probability ``spike_probability`` a uniform spike up to ``spike_max_s``."""

    floor_s: float = Field(
        2.0e-5, ge=0.0, le=0.01, description="the least lateness: the kernel's wake-up path"
    )
    mean_s: float = Field(
        4.0e-5,
        ge=0.0,
        le=0.01,
        description="mean of the exponential lateness beyond the floor (with the floor: p50 "
        "0.05 ms, p99 0.2 ms, a timerfd-woken loop on an unloaded Linux machine)",
    )
    spike_probability: float = Field(
        0.003,
        ge=0.0,
        le=1.0,
        description="share of wake-ups delayed by another task holding the CPU",
    )
    spike_max_s: float = Field(
        0.003, ge=0.0, le=0.1, description="longest such spike (uniform from 0)"
    )


class CameraSimConfig(Section):
    """When the simulated camera's frames arrive, and where it truly is (a seeded error off
    ``mount``, else off the configured ``camera.extrinsics``), with ``sim.disturbances
    .camera_frames`` and ``camera_extrinsics``."""

    frame_latency_s: float = Field(
        0.015,
        ge=0.0,
        le=1.0,
        description="exposure to the frame at the host, at least (readout, USB transfer)",
    )
    late_mean_s: float = Field(
        0.008,
        ge=0.0,
        le=1.0,
        description="mean of the seeded exponential lateness beyond frame_latency_s",
    )
    drop_probability: float = Field(
        0.02,
        ge=0.0,
        le=0.5,
        description="share of frames lost on the way (capture waits for the next exposure)",
    )
    extrinsics_sigma_m: float = Field(
        0.003,
        ge=0.0,
        le=0.1,
        description="1-sigma error of the camera's true position against camera.extrinsics, "
        "per axis (one seeded draw per world)",
    )
    extrinsics_sigma_deg: float = Field(
        0.3,
        ge=0.0,
        le=10.0,
        description="1-sigma error of its true roll, pitch and yaw, each",
    )
    mount: ExtrinsicsConfig | None = Field(
        None,
        description="where the camera is truly mounted, before the seeded error (null: "
        "camera.extrinsics); a calibration on the simulated robot writes the camera.extrinsics "
        "it started from here, so that the camera stays put once its result is included",
    )


class DisturbancesConfig(Section):
    """The switchboard of the seeded disturbances (docs/simulation.md, Disturbances): each
    on by default at its realistic size; ``enabled: false`` turns them all off at once."""

    enabled: bool = Field(True, description="false: every disturbance below is off")
    wake_jitter: bool = Field(True, description="timers wake late on virtual time (sim.scheduler)")
    link_jitter: bool = Field(
        True, description="commands take up to link.command_latency_spread_s more"
    )
    camera_frames: bool = Field(
        True, description="frames arrive late and some are dropped (sim.camera)"
    )
    camera_extrinsics: bool = Field(
        True, description="the camera's true pose is off camera.extrinsics (sim.camera)"
    )
    carriage_overrun: bool = Field(
        True,
        description="the S2's overrun grows with the leg's travel and speed; false: always "
        "its full-speed value (s2_overrun_m + s2_overrun_per_speed_s x max_speed_m_s)",
    )

    def on(self, name: str) -> bool:
        """Whether disturbance ``name`` (a field of this section) is on."""
        if name == "enabled" or name not in type(self).model_fields:
            raise ValueError(f"no disturbance named {name!r}")
        return self.enabled and bool(getattr(self, name))


class VacuumSimConfig(Section):
    """The shop vacuum, the tube mouth's seal on an apple, detachment and slip."""

    open_kpa: float = Field(1.0, ge=0.0, le=50.0, description="vacuum at an open tube")
    sealed_kpa: float = Field(12.0, gt=0.0, le=80.0, description="vacuum with a perfect seal")
    rise_tau_s: float = Field(0.15, gt=0.0, le=10.0, description="pressure rise (spin-up, hose)")
    fall_tau_s: float = Field(0.08, gt=0.0, le=10.0, description="pressure fall (leak, off)")
    capture_m: float = Field(
        0.02, gt=0.0, le=0.2, description="approach error within which a seal forms"
    )
    edge_quality: float = Field(
        0.85, gt=0.0, le=1.0, description="seal quality at the capture distance (1 at centre)"
    )
    stem_stretch_m: float = Field(
        0.03, gt=0.0, le=0.5, description="pull on an attached apple beyond this breaks the seal"
    )
    pull_credit_s: float = Field(
        0.8, ge=0.0, le=30.0, description="vacuum time a full-stretch pull is worth to the stem"
    )
    detach_dip_s: float = Field(
        0.06, ge=0.0, le=1.0, description="leak while the detached apple seats in the mouth"
    )
    hold_min_kpa: float = Field(
        2.5, gt=0.0, le=50.0, description="below this a held apple falls out"
    )
    slip_rate_per_s: float = Field(
        0.003, ge=0.0, le=100.0, description="hazard of a held apple slipping, good seal"
    )
    home_radius_m: float = Field(
        0.06, gt=0.0, le=1.0, description="release within this of home lands in the bin"
    )
    transit_s: float = Field(
        0.35,
        gt=0.0,
        le=10.0,
        description="through-tube end-effector (pick.release: tube): a detached apple's travel "
        "down the tube to the bin",
    )
    transit_spread_s: float = Field(
        0.10, ge=0.0, le=10.0, description="uniform spread (+/-) of transit_s per apple"
    )

    @model_validator(mode="after")
    def _transit_positive(self) -> Self:
        if self.transit_spread_s >= self.transit_s:
            raise ValueError(
                f"transit_spread_s ({self.transit_spread_s}) must be below transit_s "
                f"({self.transit_s}): a transit takes time"
            )
        return self


# --- faults ---------------------------------------------------------------------------------


class _Fault(Section):
    start_s: float = Field(0.0, ge=0.0, le=1.0e7, description="loop time it begins")
    duration_s: float | None = Field(None, gt=0.0, le=1.0e7, description="None: until cleared")


Board = Literal["pulse", "counter", "both"]
Axis = Literal["pan", "tilt", "both"]


class LinkLossFault(_Fault):
    """A board stops answering: calls raise LinkLost, its watchdog makes it safe."""

    name: Literal["link-loss"]
    board: Board = "both"


class CounterStallFault(_Fault):
    """The counter stops counting while the pulses (and the shaft) go on."""

    name: Literal["counter-stall"]
    axis: Axis = "both"


class LostStepsFault(_Fault):
    """A share of the pulses does not move the shaft (noise on the line, a slipping servo)."""

    name: Literal["lost-steps"]
    axis: Axis = "both"
    fraction: float = Field(0.05, ge=0.0, le=1.0)


class ValveStuckFault(_Fault):
    """The S2 spool sticks at its present opening; valve commands have no effect."""

    name: Literal["valve-stuck"]


class AirLossFault(_Fault):
    """The supply pressure is gone: the carriage sags and ignores the valve."""

    name: Literal["air-loss"]


class VacuumFailFault(_Fault):
    """The vacuum does not run when switched on."""

    name: Literal["vacuum-fail"]


class SealLeakFault(_Fault):
    """A torn foam lip: a share of the seal's vacuum is lost and held apples slip more."""

    name: Literal["seal-leak"]
    leak_fraction: float = Field(0.6, ge=0.0, le=1.0)
    slip_rate_per_s: float = Field(0.8, ge=0.0, le=100.0)


class TubeBlockedFault(_Fault):
    """Something lodged in the tube: an apple sent down it stops there (the tube stays closed)
    until the fault ends, then goes on to the bin."""

    name: Literal["tube-blocked"]


class CameraTimeoutFault(_Fault):
    """The camera delivers no frames."""

    name: Literal["camera-timeout"]


class AppleSwayFault(_Fault):
    """Wind or the platform moving: every apple on the tree swings."""

    name: Literal["apple-sway"]
    amplitude_m: float = Field(0.03, ge=0.0, le=0.5)
    hz: float = Field(1.0, gt=0.0, le=20.0)


FaultConfig = Annotated[
    LinkLossFault
    | CounterStallFault
    | LostStepsFault
    | ValveStuckFault
    | AirLossFault
    | VacuumFailFault
    | SealLeakFault
    | TubeBlockedFault
    | CameraTimeoutFault
    | AppleSwayFault,
    Field(discriminator="name"),
]

# Every fault's name, in the union's order: read off the union, so a new fault cannot be missed.
FAULT_NAMES: tuple[str, ...] = tuple(
    name
    for model in get_args(get_args(FaultConfig)[0])
    for name in get_args(model.model_fields["name"].annotation)
)


class SimConfig(Section):
    """Seed, pacing and the plant models of the simulated robot."""

    seed: int = Field(1, ge=0, le=2**32 - 1)
    realtime: bool = Field(False, description="pace to the wall clock instead of virtual time")
    substep_s: float = Field(
        0.001, ge=1.0e-5, le=0.01, description="fixed integration step of the plant"
    )
    platform_move_s: float = Field(
        3.0, ge=0.0, le=600.0, description="moving the platform on to the next tree section"
    )
    trace_len: int = Field(20000, ge=0, le=10_000_000, description="plant samples kept")
    scene: SceneConfig = SceneConfig()
    link: LinkSimConfig = LinkSimConfig()
    servos: ServoSimConfig = ServoSimConfig()
    carriage: CarriageSimConfig = CarriageSimConfig()
    vacuum: VacuumSimConfig = VacuumSimConfig()
    scheduler: SchedulerSimConfig = SchedulerSimConfig()
    camera: CameraSimConfig = CameraSimConfig()
    disturbances: DisturbancesConfig = DisturbancesConfig()
    faults: tuple[FaultConfig, ...] = Field(
        (),
        strict=False,
        description="faults on a schedule (a YAML list): a name alone, or a mapping of its name, "
        "start_s, duration_s and parameters (docs/simulation.md)",
    )

    @field_validator("faults", mode="before")
    @classmethod
    def _names_alone(cls, value: Any) -> Any:
        """``[seal-leak]`` is ``[{name: seal-leak}]``: from the start, its parameters at their
        defaults, as ``--fault seal-leak`` is."""
        if isinstance(value, list | tuple):
            return [{"name": item} if isinstance(item, str) else item for item in value]
        return value
