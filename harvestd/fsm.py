"""The pick-cycle state machine: its states, its transition table and the guards on it.

The table is the only statement of what may happen in which state: the session fires its
triggers, admits an operator's command by the sources of the command's first trigger, and
``harvestd diagram`` draws it. ``unhomed``: the arm has not been homed since the session began
or was last cleared (a reset). ``go_home`` drives the arm home and is guarded by the pan/tilt
reference being kept (a fault that may have cost counts loses it); ``declare_home`` takes the
present pose as home, which the operator has put the arm in by hand. After the detach a pick
takes one of two paths: ``returning`` and ``releasing`` (hold the apple and release it at home:
``pick.release: hold_and_return``), or ``transiting`` (the apple goes down the tube and the arm
pulls clear: ``pick.release: tube``); holding it home, a detach that sealed nothing with an
attempt left goes straight back to ``idle`` (``unsealed``), and the retry sets off from there.
"""

from __future__ import annotations

from dataclasses import dataclass

from transitions.extensions.asyncio import AsyncMachine, AsyncTimeout
from transitions.extensions.states import add_state_features

from harvestd.config.pick import PhaseTimeoutsConfig

ACTIVE_STATES = (
    "homing",
    "detecting",
    "planning",
    "approaching",
    "detaching",
    "returning",
    "releasing",
    "calibrating",
    "transiting",
)
HALTED_STATES = ("faulted", "stopped")
STATES = ("unhomed", "idle", *ACTIVE_STATES, *HALTED_STATES)
INITIAL = "unhomed"

REFERENCE_KEPT = "reference_kept"  # the guard's name: the model's property of that name
WORK_UNDER_WAY = "work_under_way"


@dataclass(frozen=True, slots=True)
class Transition:
    trigger: str
    sources: tuple[str, ...]
    dest: str
    guard: str | None = None  # a property of the model that must be true


TRANSITIONS: tuple[Transition, ...] = (
    Transition("go_home", ("unhomed", "idle", "stopped"), "homing", REFERENCE_KEPT),
    Transition("declare_home", ("unhomed", "idle", "stopped"), "homing"),
    Transition("home_reached", ("homing",), "idle"),
    Transition("detect", ("idle",), "detecting"),
    Transition("detected", ("detecting",), "planning"),
    Transition("planned", ("planning",), "idle"),
    Transition("approach", ("idle",), "approaching"),
    Transition("arrived", ("approaching",), "detaching"),
    Transition("detach_done", ("detaching",), "returning"),
    Transition("returned", ("returning",), "releasing"),
    Transition("released", ("releasing",), "idle"),
    # Nothing sealed, with an attempt left: nothing to carry home, so the retry's approach
    # starts where the arm is.
    Transition("unsealed", ("detaching",), "idle"),
    Transition("to_pose", ("idle",), "calibrating"),
    Transition("at_pose", ("calibrating",), "idle"),
    # Through-tube release (pick.release: tube): the apple goes down the tube while the carriage
    # pulls the mouth clear of the canopy; from idle the next approach starts where it is.
    Transition("into_tube", ("detaching",), "transiting"),
    Transition("tube_clear", ("transiting",), "idle"),
    Transition("fault", ("unhomed", "idle", *ACTIVE_STATES, "stopped"), "faulted"),
    Transition("halt", ACTIVE_STATES, "stopped"),
    # A stop between two picks of a command (idle, with the command under way) ends it too.
    Transition("halt", ("idle",), "stopped", WORK_UNDER_WAY),
    Transition("clear", HALTED_STATES, "unhomed"),
)


def sources(trigger: str) -> frozenset[str]:
    """Every state ``trigger`` may fire from."""
    found = frozenset(s for t in TRANSITIONS if t.trigger == trigger for s in t.sources)
    if not found:
        raise KeyError(f"no trigger {trigger!r} in the table")
    return found


def destination(trigger: str, source: str) -> str | None:
    """Where ``trigger`` leads from ``source``, or None if it may not fire there."""
    return next((t.dest for t in TRANSITIONS if t.trigger == trigger and source in t.sources), None)


# What each operator command may start from: the sources of its first trigger. A pick from
# ``unhomed`` homes first; nothing but a recovery starts from a halted state.
COMMAND_SOURCES: dict[str, frozenset[str]] = {
    "pick": (sources("detect") | sources("go_home")) - set(HALTED_STATES),
    "home": sources("go_home"),
    "declare_home": sources("declare_home") | sources("clear"),
    "reset": sources("clear") | sources("go_home"),
    "measure": frozenset({"idle"}),  # moves nothing: the arm at rest, homed
    "calibrate": sources("to_pose"),  # homed first: the poses are joint angles
}


def check_table(
    states: tuple[str, ...],
    transitions: tuple[Transition, ...],
    initial: str,
    active: tuple[str, ...],
) -> None:
    """Raise ``ValueError`` unless every state is reachable from ``initial`` and ``faulted`` is
    reachable in one step from every active state."""
    edges: dict[str, set[str]] = {s: set() for s in states}
    for t in transitions:
        for src in t.sources:
            if src not in edges or t.dest not in edges:
                raise ValueError(f"transition {src} -> {t.dest} names an unknown state")
            edges[src].add(t.dest)
    seen = {initial}
    frontier = [initial]
    while frontier:
        for nxt in edges[frontier.pop()]:
            if nxt not in seen:
                seen.add(nxt)
                frontier.append(nxt)
    unreachable = sorted(set(states) - seen)
    if unreachable:
        raise ValueError(f"states unreachable from {initial}: {', '.join(unreachable)}")
    trapped = sorted(s for s in active if "faulted" not in edges[s])
    if trapped:
        raise ValueError(f"no path to faulted from: {', '.join(trapped)}")


def mermaid() -> str:
    """The transition table as a mermaid state diagram; a guard shows in brackets."""
    lines = ["stateDiagram-v2", f"    [*] --> {INITIAL}"]
    for t in TRANSITIONS:
        label = f"{t.trigger} [{t.guard}]" if t.guard else t.trigger
        lines.extend(f"    {src} --> {t.dest}: {label}" for src in t.sources)
    return "\n".join(lines) + "\n"


@add_state_features(AsyncTimeout)
class _Machine(AsyncMachine):
    pass


def attach_machine(
    model: object, timeouts: PhaseTimeoutsConfig, on_timeout: str, after_state_change: str
) -> None:
    """Make ``model`` the state machine of the table: its ``state``, a method per trigger, each
    active state's time limit (``timeouts.<state>_s``) calling ``model.<on_timeout>``.

    Queued per model (a trigger fired from a callback runs after the one in progress); triggers
    report outcomes, they never cancel or time out (transitions' AsyncMachine swallows that)."""
    _Machine(
        model=model,
        states=[
            {"name": s, "timeout": getattr(timeouts, f"{s}_s"), "on_timeout": on_timeout}
            if s in ACTIVE_STATES
            else {"name": s}
            for s in STATES
        ],
        transitions=[
            {"trigger": t.trigger, "source": list(t.sources), "dest": t.dest}
            | ({"conditions": t.guard} if t.guard else {})
            for t in TRANSITIONS
        ],
        initial=INITIAL,
        queued="model",
        send_event=False,
        auto_transitions=False,
        after_state_change=after_state_change,
    )


check_table(STATES, TRANSITIONS, INITIAL, ACTIVE_STATES)

__all__ = [
    "ACTIVE_STATES",
    "COMMAND_SOURCES",
    "HALTED_STATES",
    "INITIAL",
    "STATES",
    "TRANSITIONS",
    "Transition",
    "attach_machine",
    "check_table",
    "destination",
    "mermaid",
    "sources",
]
