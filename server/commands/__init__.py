"""Subcommands of `stewart-console`. Each module exposes `register(subparsers)` which adds its
parser and sets `func` (called with the parsed args, returns the exit status)."""
from __future__ import annotations

from . import calibrate, check, emulator, experiment, halt, serve, stream, users

REGISTRY = [serve.register, check.register, experiment.register, emulator.register, stream.register, halt.register,
            users.register, calibrate.register]
