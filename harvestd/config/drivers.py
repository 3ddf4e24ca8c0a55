"""Which device backends drive the robot."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from harvestd.config.base import Section


class DriversConfig(Section):
    """``sim``: the in-process simulated robot; ``serial``: the boards; ``emulated``: the serial
    code against emulated boards over pseudo-ttys."""

    kind: Literal["sim", "serial", "emulated"] = Field("sim")
