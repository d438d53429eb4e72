"""The loop's parts stay small and pure: no function over 60 lines, a short step, and no part of
the loop imports the server, the 3D view or the network."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

CORE = Path(__file__).resolve().parent.parent / "control_core"
# The loop and its parts: the runtime, the control laws and the estimator, the on-line and off-line
# safety rules, and the references and generator the loop follows.
PARTS = sorted(p.relative_to(CORE).with_suffix("").as_posix()
               for d in ("runtime", "control", "safety", "planning") for p in (CORE / d).rglob("*.py"))
FORBIDDEN = ("server", "viser", "fastapi", "uvicorn", "socket", "http", "urllib", "websockets")


def functions(name: str):
    tree = ast.parse((CORE / f"{name}.py").read_text())
    return tree, [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]


@pytest.mark.parametrize("name", PARTS)
def test_no_function_longer_than_60_lines(name):
    _, funcs = functions(name)
    long = {f.name: f.end_lineno - f.lineno + 1 for f in funcs if f.end_lineno - f.lineno + 1 > 60}
    assert not long, f"control_core/{name}.py: {long}"


@pytest.mark.parametrize("name", PARTS)
def test_the_parts_import_neither_the_server_nor_the_network(name):
    tree, _ = functions(name)
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            imported.add(node.module.split(".")[0])
    assert not imported & set(FORBIDDEN), f"control_core/{name}.py imports {imported & set(FORBIDDEN)}"


def test_the_step_is_short():
    _, funcs = functions("runtime/loop")
    step = next(f for f in funcs if f.name == "step")
    assert step.end_lineno - step.lineno + 1 <= 25


def test_the_loop_is_a_small_manager_of_controllers():
    """ControlLoop: at most 250 lines and 30 methods, loop.py at most 600 lines, and no class of
    the loop's parts over 400 lines (the controllers and their helpers live in control_core/runtime/controllers)."""
    tree, _ = functions("runtime/loop")
    loop = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "ControlLoop")
    methods = [n for n in loop.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
    assert loop.end_lineno - loop.lineno + 1 <= 250
    assert len(methods) <= 30
    assert len((CORE / "runtime" / "loop.py").read_text().splitlines()) <= 600
    for name in PARTS:
        tree, _ = functions(name)
        big = {n.name: n.end_lineno - n.lineno + 1 for n in ast.walk(tree)
               if isinstance(n, ast.ClassDef) and n.end_lineno - n.lineno + 1 > 400}
        assert not big, f"control_core/{name}.py: {big}"


def test_each_cycle_reads_once_then_writes_or_closes_the_valves_once():
    """The pipeline's order seen at the driver: one read, then one write (or safe() while halted)."""
    from control_core.config import load_config
    from control_core.hardware.sim.driver import SimulatorDriver
    from control_core.runtime.loop import ControlLoop

    cfg = load_config()
    calls: list[str] = []

    class Logged(SimulatorDriver):
        def read(self):
            calls.append("read")
            return super().read()

        def write(self, u):
            calls.append("write")
            return super().write(u)

        def safe(self):
            calls.append("safe")
            return super().safe()

    loop = ControlLoop(cfg, Logged(cfg, plant="ideal", seed=1))
    for _ in range(3):
        loop.step()
    assert calls == ["read", "write"] * 3
    loop.halt("test")
    calls.clear()
    loop.step()
    assert calls == ["read", "safe"] and loop.latest().state == "halted"
