"""The vacuum tube: pressure, the seal on an apple, detachment, holding, slip and release.

Pressure is kPa below ambient at the tube, a first-order lag toward a level that depends on
what closes the mouth: nothing (``open_kpa``: air flows), an apple on the tree (``sealed_kpa``
times the seal's quality), a detached apple seated in the foam (``sealed_kpa``), less any leak.

The approach error of the mouth to an apple is its lateral offset from the apple's centre
(perpendicular to the tube axis) combined with its stand-off in front of the apple's surface
along the axis (a mouth pushed into the apple, up to its far side, has no stand-off). A seal
forms while the vacuum runs and that error is within ``capture_m``; its quality falls from 1 at
the centre to ``edge_quality`` at the capture distance.

Detachment: each apple has a stem strength ``stem_hold_s``, the vacuum time under a perfect seal
that breaks it. Progress accrues at ``(p / sealed_kpa)**2`` per second while sealed. Pulling an
attached apple away from where it hangs (by more than ``stem_stretch_m``) either breaks the stem,
if the progress plus ``pull_credit_s`` times the same pressure factor reaches its strength, or
pulls the apple out of the mouth: the seal breaks and the apple swings back.

A held apple rides at the mouth. It can slip (a hazard per second, raised by ``seal-leak``), and
it falls when the pressure is below ``hold_min_kpa``: switched off within ``home_radius_m`` of
the home mouth position that is a harvest, anywhere else a drop. What a pressure sensor sees:
a rise to the sealed level (seal), a short dip then the seated level (detach), a fall to the
open level (slip or a seal pulled off).

A through-tube end-effector (``through_tube``, the robot's ``pick.release: tube``): a detached
apple jumps into the mouth as it does on a held design (the same dip), and goes on at once down
the tube to the bin in ``transit_s`` (plus or minus ``transit_spread_s``, uniform, per apple),
vacuum or not (the tube runs down to the bin). While it is in the tube it closes it: the
pressure sensor, on the vacuum's side of the tube, reads the sealed level with the mouth open,
and no seal forms at the mouth (no air flows there). In the bin, the tube is open again. The
fault ``tube-blocked`` stops an apple in the tube until it ends. ``binned`` counts the apples
that reached the bin, either way.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from harvestd.config.sim import VacuumSimConfig
from harvestd.drivers.sim.geometry import XYZ
from harvestd.drivers.sim.scene import Apple, AppleState

EVENTS_KEPT = 1000  # vacuum events kept for inspection; older ones are dropped


@dataclass(slots=True)
class Seal:
    """The mouth closed by an apple (on the tree, or detached and held)."""

    apple: Apple
    formed_s: float
    error_m: float  # approach error when it formed
    quality: float
    mouth0: XYZ  # mouth and hanging point when it formed: the stem's stretch is measured
    rest0: XYZ  # from these
    detached: bool = False
    progress_s: float = 0.0
    detached_s: float = math.nan
    slip_hazard: float = 0.0
    slip_threshold: float = math.inf


@dataclass(slots=True)
class Transit:
    """An apple on its way down the tube since ``entered_s`` (loop s), and how much of its
    travel is left (s)."""

    apple: Apple
    left_s: float
    entered_s: float


@dataclass(frozen=True, slots=True)
class VacuumEvent:
    """What happened at the mouth, when (loop s): seal, detach, pulled_off, released_on_tree,
    slip, harvested (in the bin), dropped."""

    t_s: float
    kind: str
    apple_id: int


def approach_error(mouth: XYZ, axis: XYZ, centre: XYZ, radius_m: float) -> float:
    """Lateral offset from the tube axis and stand-off in front of the surface, combined (m);
    inf when the apple is behind the mouth."""
    rx, ry, rz = centre[0] - mouth[0], centre[1] - mouth[1], centre[2] - mouth[2]
    along = rx * axis[0] + ry * axis[1] + rz * axis[2]
    if along < -radius_m:
        return math.inf
    lateral_sq = max(0.0, rx * rx + ry * ry + rz * rz - along * along)
    standoff = max(0.0, along - radius_m)
    return math.sqrt(lateral_sq + standoff * standoff)


class VacuumPlant:
    """The tube and the shop vacuum behind it."""

    def __init__(
        self,
        config: VacuumSimConfig,
        home_mouth: XYZ,
        rng: np.random.Generator,
        *,
        through_tube: bool = False,
    ) -> None:
        self.cfg = config
        self.home_mouth = home_mouth
        self._rng = rng
        self.through_tube = through_tube
        self.on = False
        self.failed = False
        self.blocked = False  # the fault tube-blocked: an apple in the tube stays there
        self.transit: Transit | None = None  # the apple in the tube
        self.binned = 0  # apples that reached the bin
        self.leak_fraction = 0.0
        self.extra_slip_per_s = 0.0
        self.pressure_kpa = 0.0
        self.seal: Seal | None = None
        self.events: deque[VacuumEvent] = deque(maxlen=EVENTS_KEPT)  # the latest, for tests

    def active(self) -> bool:
        """Whether anything can change: otherwise ``run`` may be skipped."""
        return (
            self.on or self.seal is not None or self.transit is not None or self.pressure_kpa != 0.0
        )

    def read_kpa(self) -> float:
        """The pressure sensor: the tube's vacuum with a little noise."""
        return self.pressure_kpa + 0.05 * float(self._rng.standard_normal())

    def run(
        self,
        n: int,
        dt: float,
        times: list[float],
        path: Callable[[], tuple[list[XYZ], list[XYZ]]],
        candidates_near: Callable[[], list[Apple]],
        position_of: Callable[[Apple, float], XYZ],
    ) -> list[float]:
        """Integrate ``n`` substeps; returns the pressure after each.

        ``path()`` gives the mouth and the tube's axis after each substep (base frame), and
        ``candidates_near()`` the apples the mouth could reach during the run; each is asked at
        most once, and only if the run needs it (mostly it needs neither)."""
        cfg = self.cfg
        mouths: list[XYZ] = []
        axes: list[XYZ] = []
        candidates: list[Apple] | None = None
        rise = 1.0 - math.exp(-dt / cfg.rise_tau_s)
        fall = 1.0 - math.exp(-dt / cfg.fall_tau_s)
        sealed_level = cfg.sealed_kpa * (1.0 - self.leak_fraction)
        slip_rate = cfg.slip_rate_per_s + self.extra_slip_per_s
        p = self.pressure_kpa
        out: list[float] = []
        for i in range(n):
            t = times[i]
            running = self.on and not self.failed
            seal = self.seal
            if not running:
                target = 0.0
            elif self.transit is not None:  # the apple in the tube closes it
                target = self._off_the_stem(t, self.transit.entered_s, sealed_level)
            elif seal is None:
                target = cfg.open_kpa
            elif seal.detached:
                target = self._off_the_stem(t, seal.detached_s, sealed_level)
            else:
                target = sealed_level * seal.quality
            p += (target - p) * (rise if target > p else fall)
            if not self.on and p < 1e-3:  # the sensor cannot tell this from ambient
                p = 0.0
            if self.transit is not None:
                self._travel(t, dt, self.transit)
                out.append(p)
                continue
            if seal is None and (not running or p < 0.5 * cfg.open_kpa):
                out.append(p)
                continue
            if seal is not None and seal.detached:
                # Held: only the slip and the release matter; the mouth only for the release.
                seal.slip_hazard += slip_rate * dt
                slipped = seal.slip_hazard >= seal.slip_threshold
                if (slipped or p < cfg.hold_min_kpa) and not mouths:
                    mouths, axes = path()
                if slipped:
                    self._drop(t, seal, "slip", mouths[i])
                elif p < cfg.hold_min_kpa:
                    mouth = mouths[i]
                    home = math.dist(mouth, self.home_mouth) <= cfg.home_radius_m
                    self._drop(t, seal, "harvested" if home else "dropped", mouth)
                out.append(p)
                continue
            if seal is None and candidates is None:
                candidates = candidates_near()
            if seal is None and not candidates:
                out.append(p)
                continue
            if not mouths:
                mouths, axes = path()
            if seal is None:
                self._try_seal(t, mouths[i], axes[i], candidates or [], position_of)
            else:
                self._on_tree(t, dt, p, seal, mouths[i], position_of)
            out.append(p)
        self.pressure_kpa = p
        return out

    def _off_the_stem(self, t: float, detached_s: float, sealed_level: float) -> float:
        """The level an apple off its stem since ``detached_s`` pulls toward: a dip for
        ``detach_dip_s`` as it jumps into the mouth, then the sealed level (it is seated in the
        foam, or closes the tube on its way down)."""
        if t < detached_s + self.cfg.detach_dip_s:
            return self.cfg.open_kpa + 0.3 * (sealed_level - self.cfg.open_kpa)
        return sealed_level

    def _try_seal(
        self,
        t: float,
        mouth: XYZ,
        axis: XYZ,
        candidates: list[Apple],
        position_of: Callable[[Apple, float], XYZ],
    ) -> None:
        best: tuple[float, Apple, XYZ] | None = None
        for apple in candidates:
            if apple.state is not AppleState.ON_TREE:
                continue
            centre = position_of(apple, t)
            error = approach_error(mouth, axis, centre, apple.radius_m)
            if error <= self.cfg.capture_m and (best is None or error < best[0]):
                best = (error, apple, centre)
        if best is None:
            return
        error, apple, centre = best
        ratio = error / self.cfg.capture_m
        quality = 1.0 - (1.0 - self.cfg.edge_quality) * ratio * ratio
        self.seal = Seal(apple, t, error, quality, mouth, centre)
        self.events.append(VacuumEvent(t, "seal", apple.apple_id))

    def _on_tree(
        self,
        t: float,
        dt: float,
        p: float,
        seal: Seal,
        mouth: XYZ,
        position_of: Callable[[Apple, float], XYZ],
    ) -> None:
        cfg = self.cfg
        apple = seal.apple
        if p < cfg.hold_min_kpa and not (self.on and not self.failed):
            self.seal = None
            self.events.append(VacuumEvent(t, "released_on_tree", apple.apple_id))
            return
        factor = (p / cfg.sealed_kpa) ** 2
        seal.progress_s += factor * dt
        rest = position_of(apple, t)
        stretch = math.dist(
            (mouth[0] - seal.mouth0[0], mouth[1] - seal.mouth0[1], mouth[2] - seal.mouth0[2]),
            (rest[0] - seal.rest0[0], rest[1] - seal.rest0[1], rest[2] - seal.rest0[2]),
        )
        if seal.progress_s >= apple.stem_hold_s:
            self._detach(t, seal)
        elif stretch > cfg.stem_stretch_m:
            if seal.progress_s + cfg.pull_credit_s * factor >= apple.stem_hold_s:
                self._detach(t, seal)
            else:
                self.seal = None
                self.events.append(VacuumEvent(t, "pulled_off", apple.apple_id))

    def _travel(self, t: float, dt: float, transit: Transit) -> None:
        if self.blocked:
            return
        transit.left_s -= dt
        if transit.left_s <= 0.0:
            transit.apple.state = AppleState.HARVESTED
            self.transit = None
            self.binned += 1
            self.events.append(VacuumEvent(t, "harvested", transit.apple.apple_id))

    def _detach(self, t: float, seal: Seal) -> None:
        if self.through_tube:
            cfg = self.cfg
            spread = cfg.transit_spread_s * float(self._rng.uniform(-1.0, 1.0))
            seal.apple.state = AppleState.IN_TUBE
            self.seal = None
            self.transit = Transit(seal.apple, cfg.transit_s + spread, t)
            self.events.append(VacuumEvent(t, "detach", seal.apple.apple_id))
            return
        seal.detached = True
        seal.detached_s = t
        seal.slip_threshold = float(self._rng.exponential())
        seal.apple.state = AppleState.HELD
        self.events.append(VacuumEvent(t, "detach", seal.apple.apple_id))

    def _drop(self, t: float, seal: Seal, kind: str, mouth: XYZ) -> None:
        apple = seal.apple
        apple.state = AppleState.HARVESTED if kind == "harvested" else AppleState.DROPPED
        self.binned += kind == "harvested"
        apple.centre_m = np.array(mouth)
        self.seal = None
        self.events.append(VacuumEvent(t, kind, apple.apple_id))
