"""Every error harvestd raises on purpose, in one hierarchy.

```
HarvestdError
  ConfigError          the YAML is invalid (exit 2)
  UnreachableError     a target outside the workspace; nothing moved (exit 3)
  Fault                a fault ended the work: a ``FaultKind`` and a detail for people
    RefusedByFault     work not begun: a fault holds the session (that fault has the record)
  Busy                 another command owns the arm (one at a time)
  Refusal              refused before anything moved; ``fault``: the fault behind it
    NotReady           the session cannot do this in its present state
    ResetRefused       ``reset`` refused: the fault's cause is still there
  PickLogError         the pick log cannot be opened or is not one
  NothingToPlot        a figure asked of no attempts (an empty pick log)
  ControlSocketError   the control socket cannot be served at its path
  DaemonUnreachable    no daemon answers on the control socket (exit 5)
  ApiError             a request failed; ``code`` is the reply's error code
  DriverError          a device did not do what it was asked
    LinkLost, DeviceTimeout, WrongDevice, SensorFault, NotFitted, InvalidCommand,
    CameraUnavailable, BoardRefused, ServoFault, EstopInput
  DecodeError          a board's frame that is not a valid message (counted, never raised far)
    FramingError, CrcError, UnknownType, BadBody
  EncodeError          a message field that does not fit its wire type (the host's mistake)
  EmulatedRefusal      inside a board emulator: a request it answers with ERROR
```

A fault's identity is its ``FaultKind``: whether home must be declared again, whether the
session may be reset, how the record's outcome reads and which exit code a client gets are all
properties of the kind. The detail text is for people only; no decision reads it.
"""

from __future__ import annotations

from enum import StrEnum, unique
from typing import Literal

FaultOutcome = Literal["fault", "timeout", "stopped"]


class HarvestdError(Exception):
    """Base of every error harvestd raises on purpose."""


@unique
class FaultKind(StrEnum):
    """What ended the work. The value is the name the records, the socket and the log carry."""

    # Seen by the supervisor, in any state.
    STALE_FEEDBACK = "stale_feedback"  # no counter reading, or one older than its bound
    COUNTER_LOST = "counter_lost"  # the pulse counter's link failed
    CARRIAGE_LOST = "carriage_lost"  # the carriage transducer's link failed
    JOINT_LIMIT = "joint_limit"  # a joint past its limit (and margin)
    CARRIAGE_RANGE = "carriage_range"  # the carriage outside its stroke
    CARRIAGE_DRIFT = "carriage_drift"  # a holding carriage moved (air loss)
    SUPERVISOR_FAILED = "supervisor_failed"  # the supervisor's own check broke
    # Seen by a motion.
    TRACKING_ERROR = "tracking_error"  # (y, z) too far off the reference
    CARRIAGE_STALLED = "carriage_stalled"  # the carriage did not reach its set-point
    VACUUM_FAIL = "vacuum_fail"  # the vacuum is not running when it should
    SERVO_FAULT = "servo_fault"  # a servo's HLFB line reports a fault (it may not follow)
    OVERRUN = "overrun"  # the control loop missed its deadlines
    UNREACHABLE = "unreachable"  # a target refused inside a motion
    # Seen by the marker check (``pick.measure``).
    MARKER_MISMATCH = "marker_mismatch"  # the marker and the counters disagree on the mouth
    MARKER_CORRECTION = "marker_correction"  # the marker's correction is beyond its limit
    # A device's link or reading.
    LINK_LOST = "link_lost"
    DEVICE_TIMEOUT = "device_timeout"
    WRONG_DEVICE = "wrong_device"
    SENSOR_FAULT = "sensor_fault"
    NOT_FITTED = "not_fitted"
    DRIVER = "driver"
    # The operator and the clock.
    PICKLOG_FAILED = "picklog_failed"  # a record could not be committed to the pick log
    STOP = "stop"  # operator stop or SIGTERM: ends in ``stopped``, not ``faulted``
    ESTOP = "estop"
    TIMEOUT = "timeout"  # a state ran out of time
    INTERNAL = "internal"  # a bug: anything else raised inside the work

    @property
    def loses_reference(self) -> bool:
        """Whether the pulse counter may no longer match the joints: it missed pulses, or the
        joints moved outside its knowledge. Home must then be declared, not driven."""
        return self in _LOSES_REFERENCE

    @property
    def ends_stopped(self) -> bool:
        """Whether the session ends ``stopped`` (a stop) rather than ``faulted``."""
        return self is FaultKind.STOP

    @property
    def resettable(self) -> bool:
        """Whether ``reset`` may clear it once its cause is gone (a broken supervisor leaves
        the robot unwatched: only a restart brings it back)."""
        return self is not FaultKind.SUPERVISOR_FAILED

    @property
    def outcome(self) -> FaultOutcome:
        """The outcome of the pick record it ends."""
        if self is FaultKind.STOP:
            return "stopped"
        return "timeout" if self is FaultKind.TIMEOUT else "fault"

    @property
    def exit_code(self) -> int:
        """The exit code of a client whose work it ended (every fault is 4, see ``cli``)."""
        return 4


_LOSES_REFERENCE = frozenset(
    {
        FaultKind.STALE_FEEDBACK,
        FaultKind.COUNTER_LOST,
        FaultKind.JOINT_LIMIT,
        FaultKind.TRACKING_ERROR,
        FaultKind.SERVO_FAULT,
        FaultKind.MARKER_MISMATCH,
    }
)


class Fault(HarvestdError):
    """A fault that ended the work. ``kind`` decides what follows; ``detail`` says it to a
    person; ``by`` names who saw it (``supervisor``), or is empty."""

    def __init__(self, kind: FaultKind, detail: str, *, by: str = "") -> None:
        self.kind = FaultKind(kind)
        self.detail = detail
        self.by = by
        super().__init__(self.reason)

    @property
    def reason(self) -> str:
        """The one line the state, the record and the log show."""
        head = f"{self.by}: {self.kind}" if self.by else str(self.kind)
        return f"{head}: {self.detail}" if self.detail else head

    def noting(self, extra: str) -> Fault:
        """The same fault with ``extra`` added to its detail (what the safe state missed)."""
        return Fault(self.kind, f"{self.detail} ({extra})", by=self.by)


class RefusedByFault(Fault):
    """Work not begun because a fault holds the session, or is being entered: that fault ended
    the work and has its own record."""

    @classmethod
    def of(cls, fault: Fault) -> RefusedByFault:
        return cls(fault.kind, fault.detail, by=fault.by)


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
            value = f"{needed:.3f}" if abs(needed) < 1e6 else f"{needed:.6g}"
            msg = f"{joint} needs {value} {unit}, outside its limit {limit}".replace("  ", " ")
            if detail:
                msg += f" ({detail})"
        super().__init__(msg)


class Busy(HarvestdError):
    """Another command owns the arm: one motion at a time."""


class Refusal(HarvestdError):
    """A command refused before anything moved; ``fault``: the fault behind it, if one is."""

    def __init__(self, message: str, fault: Fault | None = None) -> None:
        self.fault = fault
        super().__init__(message)


class NotReady(Refusal):
    """The session cannot do this in its present state (faulted, stopped, not homed, ...)."""


class ResetRefused(Refusal):
    """``reset`` was refused: the fault's cause is still there (``fault``, and the message)."""


class PickLogError(HarvestdError):
    """The pick log cannot be opened, or the file is not a pick log this harvestd reads."""


class NothingToPlot(HarvestdError):
    """A figure asked of no data: a report of no attempts, a trace of no ticks (nothing is
    drawn, no file is written)."""


class ControlSocketError(HarvestdError):
    """The control socket cannot be served at its path (bad usage or configuration)."""


class DashboardError(HarvestdError):
    """The dashboard cannot listen at its address, or write its token (bad usage or
    configuration)."""


class DaemonUnreachable(HarvestdError):
    """No daemon answers on the control socket (absent, not running, or no permission)."""


class ReplyCode(StrEnum):
    """The error codes of the control socket's replies."""

    BAD_REQUEST = "bad_request"  # not JSON, not an object, or fields of the wrong kind
    TOO_LARGE = "too_large"  # the line is longer than the request size limit
    UNKNOWN_REQUEST = "unknown_request"  # "request" names no known request
    BUSY = "busy"  # a motion is running (one at a time), or too many clients/requests
    UNREACHABLE = "unreachable"  # the target is outside the workspace; nothing moved
    FAULT = "fault"  # a fault ended the work (the state is faulted; reset to go on)
    STOPPED = "stopped"  # an operator stop or SIGTERM ended the work (the state is stopped)
    NOT_READY = "not_ready"  # the robot cannot do this now (not homed, faulted, stopping)
    INTERNAL = "internal"  # a bug: logged with its traceback


class ApiError(HarvestdError):
    """A typed failure of a request; becomes ``{"ok": false, "error": {...}}``. A fault's
    ``fault_kind`` goes with it."""

    def __init__(self, code: ReplyCode, message: str, fault_kind: FaultKind | None = None) -> None:
        self.code = ReplyCode(code)
        self.message = message
        self.fault_kind = fault_kind
        super().__init__(f"{self.code}: {message}")


class DriverError(HarvestdError):
    """A device did not do what it was asked, or could not be reached. ``fault_kind``: the
    fault it is when it ends a motion."""

    fault_kind: FaultKind = FaultKind.DRIVER  # a class default; an instance may say more


class LinkLost(DriverError):
    """The link to a board is gone (unplugged, no reply within the retry budget)."""

    fault_kind = FaultKind.LINK_LOST


class DeviceTimeout(DriverError):
    """A device did not answer in time."""

    fault_kind = FaultKind.DEVICE_TIMEOUT


class WrongDevice(DriverError):
    """A port answered the handshake as another board, or with another protocol version."""

    fault_kind = FaultKind.WRONG_DEVICE


class SensorFault(DriverError):
    """A sensor reading is outside its physical range (a fault, not a measurement)."""

    fault_kind = FaultKind.SENSOR_FAULT


class NotFitted(DriverError):
    """The configuration says this sensor is not fitted on the robot."""

    fault_kind = FaultKind.NOT_FITTED


class DecodeError(HarvestdError):
    """A board's frame that is not a valid message. ``frame``: the raw bytes between
    delimiters. The link counts it and reads on; nothing moves because of it."""

    def __init__(self, message: str, frame: bytes = b"") -> None:
        super().__init__(message)
        self.frame = frame


class FramingError(DecodeError):
    """Bad COBS, or a frame too long or too short."""


class CrcError(DecodeError):
    """The CRC does not match: the frame was corrupted on the line."""


class UnknownType(DecodeError):
    """A type byte no message has."""


class BadBody(DecodeError):
    """The body's length or a field's value does not fit the message type."""


class EncodeError(HarvestdError, ValueError):
    """A message field does not fit its wire type (the host's own mistake, never the line's)."""


class InvalidCommand(DriverError, ValueError):
    """A command's argument is not a finite number (or not of its type): nothing was sent."""


class BoardRefused(DriverError):
    """A board answered a request with ERROR: ``code`` (its error code) and ``status`` (its
    status flags, ``flags`` their names) say why; ``reason`` is the code's name, ``kind`` the
    fault it is."""

    def __init__(
        self,
        board: str,
        request: str,
        code: int,
        status: int,
        reason: str,
        kind: FaultKind = FaultKind.DRIVER,
        flags: str = "",
    ) -> None:
        super().__init__(f"{board}: {request} refused: {reason} (status {flags or hex(status)})")
        self.code = code
        self.status = status
        self.fault_kind = kind


class EmulatedRefusal(HarvestdError):
    """Inside a board emulator: a request it answers with ERROR ``code`` (named ``name``)."""

    def __init__(self, code: int, name: str) -> None:
        super().__init__(name)
        self.code = code


class ServoFault(DriverError):
    """A servo's HLFB line reports a fault: the servo is in alarm and may not follow its
    pulses (the board has stopped them)."""

    fault_kind = FaultKind.SERVO_FAULT


class EstopInput(DriverError):
    """The hardware e-stop input is open (the board has stopped everything)."""

    fault_kind = FaultKind.ESTOP


class CameraUnavailable(DriverError):
    """The RealSense cannot be used; ``cause`` names why (``no_device``, ``sdk``, ...)."""

    def __init__(self, cause: str, message: str) -> None:
        super().__init__(f"camera: {message}")
        self.cause = cause


def fault_of(exc: BaseException) -> Fault:
    """The fault an error raised inside the work is: a ``Fault`` as it is, a driver error by its
    class, an unreachable target, and anything else a bug."""
    if isinstance(exc, Fault):
        return exc
    if isinstance(exc, DriverError):
        return Fault(exc.fault_kind, f"{type(exc).__name__}: {exc}")
    if isinstance(exc, UnreachableError):
        # Targets are checked before the work begins: one refused inside it leaves the machine
        # in an active state with nothing running, so it is a fault like any other.
        return Fault(FaultKind.UNREACHABLE, str(exc))
    return Fault(FaultKind.INTERNAL, f"{type(exc).__name__}: {exc}")
