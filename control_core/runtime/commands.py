"""The control loop's commands, declared once.

Each `Command` names one public method of `control_core.runtime.loop.ControlLoop` that the console
server calls to drive the loop: its arguments (name, accepted types, default), the loop states
that accept it (informative: the loop's own state checks stay authoritative, with their own
error messages) and what it returns. Everything that carries a command between the server and
the loop is derived from this table: the server's `LoopHandle` interface, the loop process's
proxy methods (the parent's side of the command pipe), the child's allow-list and its
dispatch with the argument checks of `check_arguments`.

Adding a command: its `ControlLoop` method and one `Command` here (or `register` for a loop
class of one's own); nothing else.

Pure: numpy-free even; imports only the core's records, states and statics.
"""
from __future__ import annotations

import numbers
from dataclasses import dataclass, field
from typing import Any

from .records import RunSpec
from .states import ACTIVE_STATES, START_STATES, STATES
from ..model.statics import Payload

__all__ = ["Arg", "Command", "COMMANDS", "BUILT_IN", "REQUIRED", "REAL", "POSE", "command", "register", "names", "check_arguments"]


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


#: The default of an argument that must be given.
REQUIRED: Any = _Required()

#: A number argument accepts every real number (int, float, numpy scalars); its range is the loop's check.
REAL = (numbers.Real,)
#: A pose argument: 6 numbers (cm, rad), as an array or a sequence; its values are the loop's check.
POSE = ("ndarray", list, tuple)


@dataclass(frozen=True)
class Arg:
    """One argument of a command: its name, the types it accepts (None accepted too when the
    default is None) and its default (`REQUIRED`: none)."""

    name: str
    types: tuple = ()
    default: Any = REQUIRED
    doc: str = ""

    @property
    def required(self) -> bool:
        return self.default is REQUIRED

    def accepts(self, value) -> bool:
        if value is None and self.default is None:
            return True
        if not self.types:
            return True
        for t in self.types:
            if isinstance(t, str):  # a type named by its class name (numpy's array, kept out of the imports)
                if type(value).__name__ == t:
                    return True
            elif isinstance(value, t):
                return True
        return False

    def type_names(self) -> str:
        names = [t if isinstance(t, str) else getattr(t, "__name__", str(t)) for t in self.types]
        if self.default is None:
            names.append("None")
        return " | ".join(names) or "any"


@dataclass(frozen=True)
class Command:
    """One loop command: the `ControlLoop` method of that ``name`` called with ``args``.

    states : the loop states that accept it (None: any); the loop checks, this documents.
    returns : what it returns (a type, or None for nothing).
    reply_within_s : across a process boundary, how long the caller waits for the answer (s;
        None: the host's default).
    """

    name: str
    args: tuple[Arg, ...] = ()
    states: tuple[str, ...] | None = None
    returns: Any = None
    doc: str = ""
    reply_within_s: float | None = None
    arg_names: tuple[str, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "arg_names", tuple(a.name for a in self.args))
        if self.states is not None:
            unknown = [s for s in self.states if s not in STATES]
            if unknown:
                raise ValueError(f"command {self.name!r}: unknown states {unknown}; one of {', '.join(STATES)}")

    def accepts_state(self, state: str) -> bool:
        return self.states is None or state in self.states


_NOT_ACTIVE = tuple(s for s in STATES if s not in ACTIVE_STATES)
_STREAMING = ("streaming",)

COMMANDS: dict[str, Command] = {}


def register(cmd: Command) -> Command:
    """Declare a command (a loop class of one's own adds its methods so); the same name twice
    must be the same declaration."""
    known = COMMANDS.get(cmd.name)
    if known is not None and known != cmd:
        raise ValueError(f"loop command {cmd.name!r} is declared already, differently")
    if cmd.name.startswith("_"):
        raise ValueError(f"loop command {cmd.name!r}: a command is a public method")
    COMMANDS[cmd.name] = cmd
    return cmd


for _cmd in (
    Command("start_run", (Arg("spec", (RunSpec,)),), START_STATES,
            doc="Accept a run: initial_test → homing → running → done."),
    Command("reset", (), ("halted",), doc="Clear a latched halt → idle."),
    Command("set_thresholds", (Arg("cond_halt", REAL, None, "cond(D) halt threshold"),
                               Arg("cond_rate_warn", REAL, None, "cond(D) warning rate, 1/s")),
            doc="The on-line halt threshold on cond(D) and the warning rate, from the next cycle."),
    Command("set_payload", (Arg("payload", (Payload,)),), _NOT_ACTIVE,
            doc="The payload of the loop's statics (and, on the simulator, of the simulated platform)."),
    Command("set_calibration", (Arg("values", (dict,), None, "link model values by document name"),
                                Arg("calibration_id", (str,), None)), START_STATES + ("halted",),
            doc="The calibration in force (docs/SPEC.md section 12b); None for both: nominal."),
    Command("park", (Arg("feedforward", (bool,), True),), START_STATES, doc="To the park pose → parking → parked."),
    Command("engage", (Arg("feedforward", (bool,), True),), START_STATES,
            doc="To the neutral pose → moving → holding."),
    Command("move", (Arg("pose", POSE, doc="cm, rad"), Arg("speed_scale", REAL, 1.0),
                     Arg("feedforward", (bool,), True)), START_STATES,
            doc="To a pose at a fraction of the configured limits → holding there."),
    Command("stream_start", (Arg("controller", (str,), "computed_force"), Arg("gain", REAL, None, "V/cm"),
                             Arg("tau", REAL, None, "s"), Arg("source", (str,), None),
                             Arg("feedforward", (bool,), True)), ("holding",),
            doc="From holding: follow streamed targets → streaming."),
    Command("stream_accept", (Arg("source", (str,), None),), _STREAMING, returns=str,
            doc="Follow another source; returns the source given up (None when none was bound)."),
    Command("stream_stop", (), _STREAMING, doc="streaming → holding where the platform is."),
    Command("stream_target", (Arg("pose", POSE, doc="cm, rad"), Arg("source", (str,), ""),
                              Arg("arrived", REAL, None, "s, time.monotonic() at arrival")), _STREAMING,
            returns=dict, reply_within_s=1.0, doc='One streamed target; returns {"followed", "reason"}.'),
    Command("stream_dropped", (Arg("count", (numbers.Integral,), 1),), reply_within_s=1.0,
            doc="Count targets refused before the loop."),
    Command("run_metrics", (Arg("run_id", (str,)),), returns=dict, reply_within_s=1.0,
            doc="The metrics of a run that ended (None when unknown)."),
):
    register(_cmd)

#: The commands of `ControlLoop` itself (a loop class of one's own registers more beside them).
BUILT_IN: tuple[str, ...] = tuple(COMMANDS)


def command(name: str) -> Command:
    """The declaration of ``name``; ValueError naming the known ones otherwise."""
    try:
        return COMMANDS[name]
    except KeyError:
        raise ValueError(f"unknown loop command {name!r}; one of {', '.join(COMMANDS)}") from None


def names() -> tuple[str, ...]:
    return tuple(COMMANDS)


def check_arguments(cmd: Command, args: dict) -> dict:
    """The keyword arguments of a call of ``cmd``, complete (defaults filled in), or ValueError
    naming the command, the argument, the value and what it accepts."""
    unknown = [k for k in args if k not in cmd.arg_names]
    if unknown:
        raise ValueError(f"loop command {cmd.name!r}: unknown argument(s) {', '.join(map(repr, unknown))}; "
                         f"it takes {', '.join(cmd.arg_names) or 'none'}")
    out = {}
    for a in cmd.args:
        if a.name not in args:
            if a.required:
                raise ValueError(f"loop command {cmd.name!r}: argument {a.name!r} is required")
            out[a.name] = a.default
            continue
        value = args[a.name]
        if not a.accepts(value):
            raise ValueError(f"loop command {cmd.name!r}: argument {a.name!r} must be {a.type_names()}, "
                             f"got {type(value).__name__} {value!r:.80}")
        out[a.name] = value
    return out
