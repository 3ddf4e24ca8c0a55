"""Helpers for tests on the real firmware in the loop (``drivers.kind: firmware``).

``firmware_config`` is the wall-clock configuration of ``configs/firmware.yaml`` with a short
boot (``harvestd.drivers.sim.avr.RawPort`` is the bare client for exact bytes on the line).
"""

from __future__ import annotations

from pathlib import Path

import yaml

from harvestd.config import HarvestdConfig, parse_config
from tests.hardware.emulated_rig import merge_sections

REPO = Path(__file__).resolve().parents[2]

# A shared CI machine runs the AVR, the host and the perception workers on two cores: the
# watchdog and the loop's overrun limit leave room for the host's scheduling stalls.
BASE_YAML = """
drivers:
  kind: firmware
  firmware: {boot_s: 0.05}
  link: {reply_timeout_ms: 50, watchdog_ms: 300, heartbeat_ms: 25, backoff_initial_s: 0.05,
         backoff_max_s: 0.2}
control:
  max_overruns_in_row: 60
pick:
  timeouts: {detecting_s: 60.0}
sim:
  realtime: true
"""


def firmware_config(extra: str = "") -> HarvestdConfig:
    """``configs/firmware.yaml`` with the settings above, then ``extra`` merged per section."""
    data = yaml.safe_load((REPO / "configs" / "firmware.yaml").read_text())
    for overlay in (yaml.safe_load(BASE_YAML), yaml.safe_load(extra) or {}):
        merge_sections(data, overlay)
    return parse_config(yaml.safe_dump(data), "<test>")
