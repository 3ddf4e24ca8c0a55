"""Device interfaces and the backend registry. Import backends only through ``open_robot``."""

from harvestd.drivers.interfaces import (
    Camera,
    CounterReading,
    Device,
    Frame,
    Intrinsics,
    Platform,
    PositionReading,
    PressureReading,
    PrismaticAxis,
    PulseCounter,
    RevoluteServos,
    Vacuum,
)
from harvestd.drivers.robot import Robot, open_robot

__all__ = [
    "Camera",
    "CounterReading",
    "Device",
    "Frame",
    "Intrinsics",
    "Platform",
    "PositionReading",
    "PressureReading",
    "PrismaticAxis",
    "PulseCounter",
    "RevoluteServos",
    "Robot",
    "Vacuum",
    "open_robot",
]
