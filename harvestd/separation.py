"""The pressure signature of an apple coming off the tree, found in the vacuum sensor's samples.

While the stem holds, the sealed tube reads a steady vacuum (or one still building up after the
seal). When the stem lets go the apple jumps into the mouth and the vacuum dips for a few tens
of milliseconds, then recovers as the apple seats in the foam (docs/simulation.md, "Vacuum").
A separation is that dip followed by that recovery:

1. the dip: a reading at least ``dip_kpa`` below the highest reading so far, that stays at or
   above ``floor_kpa``;
2. the recovery: readings at least ``rise_kpa`` above the lowest reading since the dip, for at
   least ``hold_s`` without a break (a single noisy sample cannot end a detach).

A seal pulled off or an apple that slips also starts with a fall, but it goes on down to the
open tube's level, below ``floor_kpa`` (the vacuum that holds an apple): that is no separation,
and the watch starts over, so a seal formed again after it (an apple swinging back into the
mouth) is a rise, not a recovery. Pure: fed one sample at a time, no I/O. kPa below ambient,
seconds.
"""

from __future__ import annotations

import math


class SeparationDetector:
    """Watches a stream of (time, pressure) samples for the dip-and-recovery of a separation."""

    def __init__(self, dip_kpa: float, rise_kpa: float, hold_s: float, floor_kpa: float) -> None:
        thresholds = (("dip_kpa", dip_kpa), ("rise_kpa", rise_kpa), ("floor_kpa", floor_kpa))
        for name, value in thresholds:
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive number of kPa, got {value}")
        if not (math.isfinite(hold_s) and hold_s >= 0.0):
            raise ValueError(f"hold_s must be a number of seconds >= 0, got {hold_s}")
        self.dip_kpa = dip_kpa
        self.rise_kpa = rise_kpa
        self.hold_s = hold_s
        self.floor_kpa = floor_kpa
        self._peak_kpa = -math.inf
        self._trough_kpa: float | None = None  # lowest reading since the dip; None before it
        self._risen_s: float | None = None  # first sample of the unbroken recovery
        self._last_s: float | None = None
        self.dip_s: float | None = None  # when the dip was seen
        self.separated_s: float | None = None  # when the recovery completed the signature

    def update(self, t_s: float, kpa: float) -> bool:
        """Take one sample (its time in seconds, its vacuum in kPa); whether the separation has
        been seen, at this sample or before. A sample with the time of the previous one is the
        same reading again (a sensor polled faster than it reports), and one older than it was
        taken before it and came late (two reads in flight): both are ignored."""
        if not math.isfinite(kpa):
            raise ValueError(f"pressure sample at {t_s} s is not a number of kPa: {kpa}")
        if not math.isfinite(t_s):
            raise ValueError(f"pressure sample time is not a number of seconds: {t_s}")
        if self.separated_s is not None:
            return True
        if self._last_s is not None and t_s <= self._last_s:
            return False  # the same reading again, or one taken before the last that came late
        self._last_s = t_s
        if kpa < self.floor_kpa:  # the seal is lost: no dip of a seating apple; start over
            self._peak_kpa = kpa
            self._trough_kpa = self._risen_s = self.dip_s = None
            return False
        if self._trough_kpa is None:
            self._peak_kpa = max(self._peak_kpa, kpa)
            if kpa <= self._peak_kpa - self.dip_kpa:
                self._trough_kpa = kpa
                self.dip_s = t_s
            return False
        if kpa < self._trough_kpa + self.rise_kpa:
            self._trough_kpa = min(self._trough_kpa, kpa)
            self._risen_s = None
            return False
        if self._risen_s is None:
            self._risen_s = t_s
        if t_s - self._risen_s >= self.hold_s:
            self.separated_s = t_s
            return True
        return False
