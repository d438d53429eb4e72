"""The loop's parts stay small and pure: no function over 60 lines, a short step, and no part of
the loop imports the server, the 3D view or the network."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

CORE = Path(__file__).resolve().parent.parent / "control_core"
PARTS = ("loop", "states", "monitors", "estimator", "controllers", "controller", "run_metrics", "scheduler",
         "reference", "records", "modes", "motion")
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


def test_the_step_is_short_and_reads_estimates_monitors_controls_writes():
    tree, funcs = functions("loop")
    step = next(f for f in funcs if f.name == "step")
    assert step.end_lineno - step.lineno + 1 <= 25
    called = [n.func.attr for n in ast.walk(step) if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)]
    for part in ("read", "_read", "_estimate", "_statics_stage", "_control_stage"):
        assert part in called
