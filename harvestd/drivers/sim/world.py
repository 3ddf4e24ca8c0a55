"""The simulated robot's whole plant in one explicit object, advanced lazily with the clock.

``World(config, start_s)`` holds the two servo axes (``pan``, ``tilt``: ``servo.ServoAxis``),
the pneumatic ``carriage`` (``carriage.Carriage``), the ``vacuum`` (``vacuum.VacuumPlant``),
the tree ``scene`` and the ``faults`` (``faults.FaultSet``). Nothing runs on its own: every
reader or writer first calls ``advance_to(loop.time())``, which integrates every model with the
fixed substep ``sim.substep_s`` from where it was to that time. Commands scheduled with
``schedule(t_s, fn)`` (the devices' link latency), fault edges and the watchdog split the
integration exactly at their substep. Same seed and config, same calls at the same times:
bit-identical results.

The firmware's API (what the board emulators and the sim devices call; ``boards.py``):

``world.pulse_board`` (the Uno):
    ``set_step_rates(pan_steps_s, tilt_steps_s)``, ``move_to_counts(pan_counts, tilt_counts)``,
    ``stop_pulses()``, ``position_counts() -> (pan, tilt)`` (its own step registers),
    ``set_valve_setpoint(position_m)``, ``set_valve_volts(volts)``, ``valve_hold()``,
    ``read_transducer_m()``, ``set_vacuum(on)``, ``read_vacuum_kpa()``, ``ping()``,
    ``set_watchdog_ms(ms)``; ``watchdog_trips`` counts the watchdog's actions.
``world.counter_board`` (the Teensy):
    ``read_counts() -> (pan, tilt)``, ``zero_counts()``.

Ground truth for tests and the true figures (``truth.WorldTruth``): ``scene`` (apple centres
current: sway, held apples at the mouth), ``joint_truth()``, ``tube_mouth_m()``,
``rest_mouth_m()`` (where the mouth comes to rest) and ``tube_axis()`` (the plant's own
geometry, ``geometry.ArmChain``), ``camera_extrinsics`` (where the camera truly is:
``camera.extrinsics`` plus the seeded calibration error of ``sim.camera``), ``trace`` (one
``TraceSample`` per substep, bounded), ``vacuum.seal``, ``vacuum.transit`` (an apple in the
tube) and ``vacuum.events`` (the latest 1000), ``bin_count`` (apples in the bin),
``next_tree()``. ``rng_for(name)`` gives each subsystem its own generator, derived from
``sim.seed`` and the name only.
"""

from __future__ import annotations

import heapq
import itertools
import math
import zlib
from collections import deque
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from harvestd.config import HarvestdConfig
from harvestd.config.camera import ExtrinsicsConfig
from harvestd.config.sim import CameraSimConfig
from harvestd.drivers.sim.boards import CounterBoard, PulseBoard
from harvestd.drivers.sim.carriage import SETPOINT, VOLTS, Carriage
from harvestd.drivers.sim.faults import FaultSet
from harvestd.drivers.sim.geometry import XYZ, ArmChain, JointTruth, Position
from harvestd.drivers.sim.scene import Apple, AppleState, Scene, generate_scene
from harvestd.drivers.sim.servo import PAN_TIMER, TILT_TIMER, VELOCITY, ServoAxis
from harvestd.drivers.sim.vacuum import VacuumPlant

_NAN = math.nan
_EPS = 1e-9
_CANDIDATES_S = 0.02  # how long a list of apples near the mouth stays valid
REST_HORIZON_S = 2.0  # how far ahead ``rest_mouth_m`` looks for the plant at rest


class TraceSample(NamedTuple):
    """The plant after one substep. Rates are step pulses/s (signed), shaft velocities motor
    rad/s, joints rad, carriage m; ``valve_setpoint_m`` / ``valve_volts`` are NaN unless the
    valve is in that mode (both NaN: hold); commanded rates are NaN in positioning mode."""

    t_s: float
    pan_cmd_steps_s: float
    tilt_cmd_steps_s: float
    pan_pulse_hz: float
    tilt_pulse_hz: float
    pan_shaft_rad_s: float
    tilt_shaft_rad_s: float
    pan_joint_rad: float
    tilt_joint_rad: float
    carriage_m: float
    valve_setpoint_m: float
    valve_volts: float
    vacuum_on: bool
    vacuum_kpa: float


class _Candidates(NamedTuple):
    """On-tree apples near the mouth, listed at the joints ``joints`` (pan, tilt, carriage)."""

    valid_k: int  # the last substep the list may serve
    joints: XYZ
    apples: list[Apple]
    clearance_m: float  # how far the mouth must move before it can seal on any of them


def true_extrinsics(
    configured: ExtrinsicsConfig, sim: CameraSimConfig, rng: np.random.Generator
) -> ExtrinsicsConfig:
    """The camera's true pose: ``configured`` plus one seeded Gaussian draw per axis, of sigma
    ``sim.extrinsics_sigma_m`` on x, y, z (m) and ``sim.extrinsics_sigma_deg`` on roll, pitch,
    yaw (deg), base frame. The perception keeps the configured pose: the difference is the
    calibration error."""
    dx, dy, dz = (float(v) for v in rng.normal(0.0, sim.extrinsics_sigma_m, 3))
    dr, dp, dw = (float(v) for v in rng.normal(0.0, sim.extrinsics_sigma_deg, 3))
    c = configured

    def turn(deg: float) -> float:  # roll and yaw wrap at +-180 deg
        return (deg + 180.0) % 360.0 - 180.0

    return ExtrinsicsConfig(
        x_m=c.x_m + dx,
        y_m=c.y_m + dy,
        z_m=c.z_m + dz,
        roll_deg=turn(c.roll_deg + dr),
        pitch_deg=min(max(c.pitch_deg + dp, -90.0), 90.0),
        yaw_deg=turn(c.yaw_deg + dw),
    )


class World:
    """The plant of the simulated robot. ``start_s`` is the loop time it starts at."""

    def __init__(self, config: HarvestdConfig, start_s: float = 0.0) -> None:
        self.config = config
        sim = config.sim
        arm = config.arm
        self.dt_s = sim.substep_s
        self.start_s = float(start_s)
        self._k = 0  # substeps done
        self._rngs: dict[str, np.random.Generator] = {}
        self.arm = ArmChain.from_config(arm)  # the plant's own geometry (geometry.py)

        def axis(name: str) -> ServoAxis:
            joint = arm.pan if name == "pan" else arm.tilt
            backlash_deg = (
                sim.servos.pan_backlash_deg if name == "pan" else sim.servos.tilt_backlash_deg
            )
            home_deg = arm.home.pan_deg if name == "pan" else arm.home.tilt_deg
            return ServoAxis(
                sim.servos,
                counts_per_rev=joint.counts_per_rev,
                gear_ratio=joint.gear_ratio,
                backlash_rad=math.radians(backlash_deg),
                move_rate_hz=joint.max_velocity_rad_s * joint.counts_per_rad,
                move_accel_hz_s=joint.max_acceleration_rad_s2 * joint.counts_per_rad,
                rng=self.rng_for(f"servo.{name}"),
                joint_offset_rad=math.radians(home_deg),
                timer=None
                if sim.servos.pulse_timers == "one_timer"
                else (PAN_TIMER if name == "pan" else TILT_TIMER),
            )

        self.pan = axis("pan")
        self.tilt = axis("tilt")
        self.carriage = Carriage(
            sim.carriage,
            arm.prismatic.min_m,
            arm.prismatic.max_m,
            self.rng_for("carriage"),
            travel_overrun=sim.disturbances.on("carriage_overrun"),
        )
        self.carriage.position_m = arm.home.prismatic_m
        self.home_mouth: XYZ = self.arm.mouth(
            math.radians(arm.home.pan_deg), math.radians(arm.home.tilt_deg), arm.home.prismatic_m
        )
        self.vacuum = VacuumPlant(
            sim.vacuum,
            self.home_mouth,
            self.rng_for("vacuum"),
            through_tube=config.pick.release == "tube",
        )
        self._scene = generate_scene(sim.scene, self.rng_for("scene"))
        mount = sim.camera.mount or config.camera.extrinsics
        self.camera_extrinsics = (
            true_extrinsics(mount, sim.camera, self.rng_for("camera.pose"))
            if sim.disturbances.on("camera_extrinsics")
            else mount
        )
        self._scene_k = -1
        self._candidate_cache: _Candidates | None = None
        self._sway_fault: tuple[float, float] | None = None  # amplitude m, Hz
        self.pulse_board = PulseBoard(
            self, config.drivers.link.watchdog_ms, config.pick.vacuum.safe_state == "on"
        )
        self.counter_board = CounterBoard(self)
        self.trace: deque[TraceSample] = deque(maxlen=sim.trace_len)
        self._events: list[tuple[int, int, Callable[[], None]]] = []
        self._seq = itertools.count()
        self._fault_k = math.inf
        self.faults = FaultSet(sim.faults, lambda: self._k * self.dt_s, self._apply_faults)
        self._apply_faults()

    # --- time ----------------------------------------------------------------------------

    @property
    def now_s(self) -> float:
        """The plant's time, on the loop clock (s)."""
        return self.start_s + self._k * self.dt_s

    @property
    def elapsed_s(self) -> float:
        """Seconds since the world started (the faults' time base)."""
        return self._k * self.dt_s

    def _k_at(self, t_s: float) -> int:
        """The first substep at or after loop time ``t_s``."""
        return math.ceil((t_s - self.start_s) / self.dt_s - _EPS)

    def acts_at(self, t_s: float) -> float:
        """The loop time at which an action scheduled for ``t_s`` runs: its substep's start."""
        return self.start_s + self._k_at(t_s) * self.dt_s

    def schedule(self, t_s: float, action: Callable[[], None]) -> None:
        """Run ``action`` when the plant reaches loop time ``t_s`` (now if that has passed)."""
        k = self._k_at(t_s)
        if k <= self._k:
            action()
        else:
            heapq.heappush(self._events, (k, next(self._seq), action))

    def advance_to(self, t_s: float) -> None:
        """Integrate the plant up to loop time ``t_s`` (to the substep at or before it)."""
        k_end = math.floor((t_s - self.start_s) / self.dt_s + _EPS)
        while self._k < k_end:
            k_next = min(k_end, self._next_event_k())
            if k_next > self._k:
                self._run(k_next - self._k)
                self._k = k_next
            self._fire_due()

    def _next_event_k(self) -> int:
        k = self._events[0][0] if self._events else 1 << 62
        deadline = self.pulse_board.watchdog_deadline_s()
        if deadline is not None:
            k = min(k, self._k_at(deadline))
        if self._fault_k < k:
            k = int(self._fault_k)
        return max(k, self._k + 1)

    def _fire_due(self) -> None:
        while self._events and self._events[0][0] <= self._k:
            heapq.heappop(self._events)[2]()
        deadline = self.pulse_board.watchdog_deadline_s()
        if deadline is not None and self._k >= self._k_at(deadline):
            self.pulse_board.trip_watchdog()
        if self._fault_k <= self._k:
            self._apply_faults()

    # --- randomness ----------------------------------------------------------------------

    def rng_for(self, name: str) -> np.random.Generator:
        """The generator of subsystem ``name``: from ``sim.seed`` and the name alone, so adding
        a subsystem never changes another's stream. The same object on every call."""
        rng = self._rngs.get(name)
        if rng is None:
            key = zlib.crc32(name.encode("utf-8"))
            rng = np.random.default_rng(
                np.random.SeedSequence(self.config.sim.seed, spawn_key=(key,))
            )
            self._rngs[name] = rng
        return rng

    # --- faults --------------------------------------------------------------------------

    def _apply_faults(self) -> None:
        faults = self.faults
        stall = faults.get("counter-stall")
        lost = faults.get("lost-steps")
        for name, axis in (("pan", self.pan), ("tilt", self.tilt)):
            axis.counter_stalled = stall is not None and getattr(stall, "axis", "") in (
                name,
                "both",
            )
            hit = lost is not None and getattr(lost, "axis", "") in (name, "both")
            axis.lost_fraction = float(getattr(lost, "fraction", 0.0)) if hit else 0.0
        self.carriage.stick(faults.active("valve-stuck"))
        self.carriage.air_lost = faults.active("air-loss")
        self.vacuum.failed = faults.active("vacuum-fail")
        self.vacuum.blocked = faults.active("tube-blocked")
        leak = faults.get("seal-leak")
        self.vacuum.leak_fraction = float(getattr(leak, "leak_fraction", 0.0))
        self.vacuum.extra_slip_per_s = float(getattr(leak, "slip_rate_per_s", 0.0))
        sway = faults.get("apple-sway")
        self._sway_fault = (
            None
            if sway is None
            else (float(getattr(sway, "amplitude_m", 0.0)), float(getattr(sway, "hz", 0.0)))
        )
        self._scene_k = -1
        self._candidate_cache = None  # the sway may have changed
        edge = faults.next_change_after(self.elapsed_s)
        self._fault_k = math.inf if edge == math.inf else self._k_at(self.start_s + edge)

    # --- integration ---------------------------------------------------------------------

    def _run(self, n: int) -> None:
        dt = self.dt_s
        k0 = self._k
        start = self.start_s
        times = [start + (k0 + i + 1) * dt for i in range(n)]
        pan_rates: list[float] = []
        pan_vels: list[float] = []
        pans: list[float] = []
        tilt_rates: list[float] = []
        tilt_vels: list[float] = []
        tilts: list[float] = []
        pan_cmd = self.pan.commanded_hz if self.pan.mode == VELOCITY else _NAN
        tilt_cmd = self.tilt.commanded_hz if self.tilt.mode == VELOCITY else _NAN
        self.pan.run(n, dt, pan_rates, pan_vels, pans)
        self.tilt.run(n, dt, tilt_rates, tilt_vels, tilts)
        carriage = self.carriage
        valve_m = carriage.setpoint_m if carriage.mode == SETPOINT else _NAN
        valve_v = carriage.volts if carriage.mode == VOLTS else _NAN
        xs: list[float] = []
        carriage.run(n, dt, xs)
        vacuum = self.vacuum
        vacuum_on = vacuum.on
        if vacuum.active():
            kpas: list[float] = vacuum.run(
                n,
                dt,
                times,
                lambda: self.arm.along_path(pans, tilts, xs),
                lambda: self._candidates(n * dt, pans, tilts, xs),
                self.apple_position,
            )
        else:
            kpas = [vacuum.pressure_kpa] * n
        if self.trace.maxlen != 0:
            rep = itertools.repeat
            self.trace.extend(
                map(
                    TraceSample._make,
                    zip(
                        times,
                        rep(pan_cmd),
                        rep(tilt_cmd),
                        pan_rates,
                        tilt_rates,
                        pan_vels,
                        tilt_vels,
                        pans,
                        tilts,
                        xs,
                        rep(valve_m),
                        rep(valve_v),
                        rep(vacuum_on),
                        kpas,
                        strict=False,
                    ),
                )
            )

    def _candidates(
        self, span_s: float, pans: list[float], tilts: list[float], xs: list[float]
    ) -> list[Apple]:
        """On-tree apples the mouth could seal on along a run of ``span_s`` seconds through
        these joints (ending at the present ones): a superset, or none when it cannot come
        close enough to any. The list is kept for up to ``_CANDIDATES_S`` while the mouth stays
        within 5 cm of where it was made."""
        d3 = self.arm.d3_m

        def moved(since: XYZ) -> float:
            # The mouth is d3 from both revolute axes: it moves at most d3 per radian of
            # either, and as far as the carriage. No need to know where it is.
            pan, tilt, x = since
            return max(
                d3 * (abs(p - pan) + abs(t - tilt)) + abs(c - x)
                for p, t, c in zip(pans, tilts, xs, strict=True)
            )

        cached = self._candidate_cache
        fresh = cached is not None and span_s <= _CANDIDATES_S and self._k <= cached.valid_k
        travel = moved(cached.joints) if cached is not None and fresh else math.inf
        if cached is None or travel >= 0.05:
            cached = self._list_candidates(span_s)
            travel = moved(cached.joints)
        return [] if travel < cached.clearance_m else cached.apples

    def _list_candidates(self, span_s: float) -> _Candidates:
        joints = (self.pan.joint_rad, self.tilt.joint_rad, self.carriage.position_m)
        mouth = self.arm.mouth(*joints)
        # Reach: the mouth's travel (at most ~3 m/s) over the list's life and the tolerance
        # above, an apple's radius and the capture distance, and its sway.
        capture = self.config.sim.vacuum.capture_m
        reach = 0.06 + 3.0 * max(span_s, _CANDIDATES_S) + 0.1 + capture
        fault_sway = self._sway_fault[0] if self._sway_fault is not None else 0.0
        apples = []
        clearance = math.inf
        for apple in self._scene.apples:
            if apple.state is AppleState.ON_TREE:
                c = apple.rest_m
                sway = float(np.abs(apple.sway_amplitude_m).sum()) + fault_sway
                distance = math.dist(mouth, (float(c[0]), float(c[1]), float(c[2])))
                if distance < reach + sway:
                    apples.append(apple)
                    # A mouth more than radius + capture from the centre cannot seal on it.
                    clearance = min(clearance, distance - sway - apple.radius_m - capture)
        self._candidate_cache = _Candidates(
            self._k + round(_CANDIDATES_S / self.dt_s), joints, apples, clearance
        )
        return self._candidate_cache

    def apple_position(self, apple: Apple, t_s: float) -> XYZ:
        """Where an apple hanging on the tree is at loop time ``t_s`` (sway), metres."""
        rest = apple.rest_m
        x, y, z = float(rest[0]), float(rest[1]), float(rest[2])
        if apple.sway_hz > 0.0:
            s = math.sin(2.0 * math.pi * apple.sway_hz * t_s + apple.sway_phase_rad)
            amp = apple.sway_amplitude_m
            x, y, z = x + float(amp[0]) * s, y + float(amp[1]) * s, z + float(amp[2]) * s
        if self._sway_fault is not None:
            amplitude, hz = self._sway_fault
            s = amplitude * math.sin(2.0 * math.pi * hz * t_s + apple.sway_phase_rad)
            axis = apple.sway_axis
            x, y, z = x + float(axis[0]) * s, y + float(axis[1]) * s, z + float(axis[2]) * s
        return x, y, z

    # --- ground truth --------------------------------------------------------------------

    def joint_truth(self) -> JointTruth:
        """The true tube-side joints: pan, tilt (rad) and carriage (m)."""
        return JointTruth(self.pan.joint_rad, self.tilt.joint_rad, self.carriage.position_m)

    def tube_mouth_m(self) -> Position:
        """The tube mouth in the base frame (the plant's chain at the true joints), metres."""
        return Position(*self._mouth())

    def rest_mouth_m(self) -> Position:
        """Where the tube mouth comes to rest if nothing more is commanded, base frame, metres:
        pan and tilt with their pulses stopped (the shafts' lag and the gearboxes' backlash
        played out), the carriage with its valve as it is, forecast on copies for at most
        ``REST_HORIZON_S``. The plant itself is not advanced; a command still on the link is
        not in the forecast."""
        dt, horizon = self.dt_s, REST_HORIZON_S
        return Position(
            *self.arm.mouth(
                self.pan.rest_joint_rad(dt, horizon),
                self.tilt.rest_joint_rad(dt, horizon),
                self.carriage.rest_m(dt, horizon),
            )
        )

    def tube_axis(self) -> XYZ:
        """Unit vector along the tube, out of the mouth, base frame (at the true joints)."""
        return self.arm.axis(self.pan.joint_rad, self.tilt.joint_rad)

    def _mouth(self) -> XYZ:
        return self.arm.mouth(self.pan.joint_rad, self.tilt.joint_rad, self.carriage.position_m)

    @property
    def bin_count(self) -> int:
        """Apples in the bin: released at home, or down the tube (the bin counter)."""
        return self.vacuum.binned

    @property
    def scene(self) -> Scene:
        """The tree section, every apple's ``centre_m`` brought to the present."""
        if self._scene_k != self._k:
            self._refresh_scene()
        return self._scene

    def _refresh_scene(self) -> None:
        seal = self.vacuum.seal
        now = self.now_s
        for apple in self._scene.apples:
            if seal is not None and seal.apple is apple:
                mouth, axis = self.arm.pose(
                    self.pan.joint_rad, self.tilt.joint_rad, self.carriage.position_m
                )
                r = apple.radius_m  # seated in the mouth, centre one radius ahead of it
                apple.centre_m = np.array([mouth[i] + r * axis[i] for i in range(3)])
            elif apple.state is AppleState.ON_TREE:
                apple.centre_m = np.array(self.apple_position(apple, now))
        self._scene_k = self._k

    def replace_apples(self, apples: list[Apple]) -> None:
        """Hang exactly these apples on the tree (tests and benchmarks set up scenes)."""
        self.vacuum.seal = None
        self._scene = Scene(list(apples))
        self._scene_k = -1
        self._candidate_cache = None

    def shift_apple(self, apple_id: int, rest_m: tuple[float, float, float] | None) -> None:
        """An apple on the tree moves to hang at ``rest_m`` (a branch knocked), or with None
        falls to the ground (tests set up what a frame taken later must show)."""
        apple = next(a for a in self._scene.apples if a.apple_id == apple_id)
        if rest_m is None:
            apple.state = AppleState.DROPPED
        else:
            apple.rest_m = np.array(rest_m, dtype=np.float64)
            apple.centre_m = apple.rest_m.copy()
        self._scene_k = -1
        self._candidate_cache = None

    def next_tree(self) -> Scene:
        """The platform moves on: a new seeded tree section. An apple held in the tube stays."""
        seal = self.vacuum.seal
        if seal is not None and not seal.detached:
            self.vacuum.seal = None  # the tree pulls it out of the mouth as the platform moves
            seal = None
        first_id = max((a.apple_id for a in self._scene.apples), default=-1) + 1
        scene = generate_scene(self.config.sim.scene, self.rng_for("scene"), first_id)
        if seal is not None:
            scene.apples.append(seal.apple)
        self._scene = scene
        self._scene_k = -1
        self._candidate_cache = None
        return self.scene
