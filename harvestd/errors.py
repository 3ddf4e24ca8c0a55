"""The project's typed errors: every error a user or a device can cause is one of these."""

from __future__ import annotations


class HarvestdError(Exception):
    """Base of every error harvestd raises on purpose."""


class ConfigError(HarvestdError):
    """The YAML configuration is invalid; ``errors`` holds one ``file:line: path: message`` each."""

    def __init__(self, errors: list[str]) -> None:
        self.errors = errors
        super().__init__("\n".join(errors))


class UnreachableError(HarvestdError):
    """A target the arm cannot reach, or that needs a joint outside its limits.

    ``joint`` names the joint (``pan``, ``tilt``, ``prismatic``); ``needed`` is the value the
    target needs and ``limit`` the bound it violates, both in the joint's display unit.
    """

    def __init__(
        self, joint: str, needed: float | None, limit: str, detail: str = "", unit: str = ""
    ) -> None:
        self.joint = joint
        self.needed = needed
        self.limit = limit
        if needed is None:
            msg = f"{joint}: target is out of reach ({detail}); needs {limit}"
        else:
            msg = f"{joint} needs {needed:.3f} {unit}, outside its limit {limit}".replace("  ", " ")
            if detail:
                msg += f" ({detail})"
        super().__init__(msg)


class ResetRefused(HarvestdError):
    """``reset`` was refused: the fault's cause is still there (the message names it)."""


class DriverError(HarvestdError):
    """A device did not do what it was asked, or could not be reached."""


class LinkLost(DriverError):
    """The link to a board is gone (unplugged, no reply within the retry budget)."""


class DeviceTimeout(DriverError):
    """A device did not answer in time."""


class WrongDevice(DriverError):
    """A port answered the handshake as another board, or with another protocol version."""


class SensorFault(DriverError):
    """A sensor reading is outside its physical range (a fault, not a measurement)."""


class NotFitted(DriverError):
    """The configuration says this sensor is not fitted on the robot."""
