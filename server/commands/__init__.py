"""Subcommands of `stewart-console`. Each module exposes `register(subparsers)` which adds its
parser and sets `func` (called with the parsed args, returns the exit status)."""
from __future__ import annotations

import importlib

_MODULES = ["check", "experiment", "emulator", "serve"]

REGISTRY = []
for _name in _MODULES:
    try:
        _mod = importlib.import_module(f"{__name__}.{_name}")
    except ModuleNotFoundError as exc:
        if exc.name != f"{__name__}.{_name}":
            raise
        continue
    REGISTRY.append(_mod.register)
