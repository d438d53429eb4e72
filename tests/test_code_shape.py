"""The shape of the code, read with `ast`: no function longer than 60 lines in control_core/ and
server/, no import cycle between their modules (imports inside functions count too), and the
pure mathematics never imports the server, viser or the network."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("control_core", "server")
MAX_FUNCTION_LINES = 60
PURE = ("kinematics", "statics", "hydraulics", "controller", "orientation", "trajectory", "safety", "motion",
        "stream_format", "config", "errors", "geometry", "rigid_body", "states", "controllers", "monitors",
        "estimator", "records", "reference", "run_metrics", "commands")
#: The loop's host and the halt port, split by responsibility: no module over this many lines,
#: no class over CLASS_LINES.
HOST_MODULES = ("server/loop_host/*.py", "server/loop_handle.py", "server/loop_process.py", "server/halt_port.py",
                "server/halt_listener.py")
MODULE_LINES = 600
CLASS_LINES = 400


def modules() -> dict[str, Path]:
    out = {}
    for package in PACKAGES:
        for path in (REPO / package).rglob("*.py"):
            rel = path.relative_to(REPO).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            out[".".join(parts)] = path
    return out


MODULES = modules()


def imports_of(name: str, path: Path) -> set[str]:
    """Intra-project modules imported anywhere in the file (absolute or relative)."""
    tree = ast.parse(path.read_text())
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module or ""
            targets = [prefix] + [f"{prefix}.{a.name}" for a in node.names]
        else:
            continue
        for t in targets:
            if t in MODULES and t != name:
                found.add(t)
    return found


def long_functions() -> dict[str, list[str]]:
    """Functions longer than MAX_FUNCTION_LINES, per file (path relative to the repository)."""
    long: dict[str, list[str]] = {}
    for name, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    rel = path.relative_to(REPO).as_posix()
                    long.setdefault(rel, []).append(f"{rel}:{node.lineno} {node.name} ({lines} lines)")
    return long


def test_no_function_longer_than_60_lines():
    long = long_functions()
    found = [f for fs in long.values() for f in fs]
    assert not found, "functions longer than 60 lines:\n" + "\n".join(found)


def test_no_import_cycle():
    graph = {name: imports_of(name, path) for name, path in MODULES.items()}
    # A package's __init__ re-exporting its submodules is not a cycle of behaviour.
    for name in graph:
        graph[name] = {t for t in graph[name] if not name.startswith(t + ".")}
    cycles, state = [], {}

    def visit(node: str, stack: list[str]) -> None:
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                cycles.append(" → ".join(stack[stack.index(nxt):] + [nxt]))
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = "done"

    for name in sorted(graph):
        if name not in state:
            visit(name, [])
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


@pytest.mark.parametrize("module", PURE)
def test_pure_mathematics_imports_no_server_viser_or_network(module):
    path = REPO / "control_core" / f"{module}.py"
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level:
            names.add((node.module or "").split(".")[0])
    assert not names & {"server", "viser", "fastapi", "socket", "asyncio", "uvicorn", "httpx", "websockets",
                        "pymodbus"}, names


def test_the_loop_host_and_the_halt_port_are_split_into_small_modules_and_classes():
    paths = sorted({p for pattern in HOST_MODULES for p in REPO.glob(pattern)})
    assert len(paths) >= 9, paths
    too_long = []
    for path in paths:
        text = path.read_text()
        rel = path.relative_to(REPO).as_posix()
        if text.count("\n") > MODULE_LINES:
            too_long.append(f"{rel}: {text.count(chr(10))} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ClassDef) and node.end_lineno - node.lineno + 1 > CLASS_LINES:
                too_long.append(f"{rel}:{node.lineno} class {node.name} ({node.end_lineno - node.lineno + 1} lines)")
    assert not too_long, "\n".join(too_long)
