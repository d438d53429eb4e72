"""The loop's commands (declared once, `control_core.runtime.commands`) on both sides of a host.

Server side: `signature` of a command as a method, the `LoopHandle` interface's stubs
(`protocol_members`), and the proxy methods of a host that sends a command and waits for its
answer (`CommandProxies`, one generic mechanism: a method per command declared when the host
class is made, and commands registered later reached through ``__getattr__``).
Loop side: `dispatch` checks a command and its arguments against the declaration and calls
the loop's method of that name.
"""
from __future__ import annotations

import inspect

from control_core.runtime.commands import COMMANDS, REQUIRED, Command, check_arguments, command

__all__ = ["LOOP_COMMANDS", "CommandProxies", "dispatch", "protocol_members", "signature"]

#: The loop's commands a host runs (an allow-list: nothing else is callable); a live view of
#: the declaration.
LOOP_COMMANDS = COMMANDS.keys()


def signature(cmd: Command) -> inspect.Signature:
    """``(self, <the declared arguments with their defaults>)``."""
    params = [inspect.Parameter("self", inspect.Parameter.POSITIONAL_OR_KEYWORD)]
    for a in cmd.args:
        default = inspect.Parameter.empty if a.default is REQUIRED else a.default
        params.append(inspect.Parameter(a.name, inspect.Parameter.POSITIONAL_OR_KEYWORD, default=default,
                                        annotation=a.type_names()))
    returns = "None" if cmd.returns is None else f"{getattr(cmd.returns, '__name__', cmd.returns)} | None"
    return inspect.Signature(params, return_annotation=returns)


def _method(cmd: Command, body):
    body.__name__ = body.__qualname__ = cmd.name
    body.__signature__ = signature(cmd)
    body.__doc__ = cmd.doc
    return body


def protocol_members() -> dict:
    """A stub per declared command, for the `LoopHandle` protocol's body."""
    def stub(cmd: Command):
        def member(self, *args, **kwargs):
            ...
        return _method(cmd, member)
    return {name: stub(cmd) for name, cmd in COMMANDS.items()}


def proxy(cmd: Command):
    """The method that sends ``cmd`` with its arguments (bound as a call of the loop's method
    would bind them: TypeError for a wrong call) to ``self._command(name, kwargs, timeout)``."""
    sig = signature(cmd)

    def call(self, *args, **kwargs):
        bound = sig.bind(self, *args, **kwargs)
        sent = {k: v for k, v in bound.arguments.items() if k != "self"}
        return self._command(cmd.name, sent, cmd.reply_within_s)
    return _method(cmd, call)


class CommandProxies:
    """Base of a host that proxies the loop's commands: every command declared when a subclass
    is made becomes a method (unless the subclass defines its own); one declared later is
    reached by name all the same. The subclass implements ``_command(name, kwargs, timeout)``."""

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        for name, cmd in COMMANDS.items():
            if not any(name in vars(k) for k in cls.__mro__ if k is not CommandProxies):
                setattr(cls, name, proxy(cmd))

    def __getattr__(self, name: str):
        cmd = COMMANDS.get(name)
        if cmd is None or name.startswith("_"):
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        return proxy(cmd).__get__(self, type(self))

    def _command(self, name: str, kwargs: dict, timeout: float | None):
        raise NotImplementedError


def dispatch(loop, name: str, kwargs: dict):
    """Run the declared command ``name`` on ``loop`` (ValueError for an undeclared command or a
    bad argument, before the loop is touched); the loop's own checks follow."""
    cmd = command(name)
    return getattr(loop, cmd.name)(**check_arguments(cmd, kwargs))
