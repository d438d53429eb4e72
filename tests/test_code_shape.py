"""The shape of the code, read with `ast`: no function longer than 60 lines in control_core/ and
server/, no module of server/ over 600 lines and no class there over 400, no import cycle
between their modules (imports inside functions count too), and the pure mathematics never
imports the server, viser or the network."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("control_core", "server")
MAX_FUNCTION_LINES = 60
#: The drivers, the plant and the configuration: split by responsibility, no god class or module.
MAX_CLASS_LINES = 400
MAX_MODULE_LINES = 600
SPLIT_MODULES = ("control_core/drivers", "control_core/plant", "control_core/config")
PURE = ("kinematics", "statics", "hydraulics", "controller", "orientation", "trajectory", "safety", "motion",
        "stream_format", "config", "config_base", "config_hardware", "config_limits", "errors", "geometry",
        "rigid_body", "states", "controllers", "monitors", "estimator", "records", "reference", "run_metrics", "pose")
MAX_SERVER_MODULE_LINES = 600
MAX_SERVER_CLASS_LINES = 400
#: Server modules still over those sizes, to be split in turn (each must still be over: the list
#: only shrinks).
LARGE_SERVER_MODULES = ("server/halt_port.py", "server/loop_process.py")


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


def oversized_server_parts() -> dict[str, list[str]]:
    """Server modules over MAX_SERVER_MODULE_LINES lines or with a class over
    MAX_SERVER_CLASS_LINES, per file (path relative to the repository)."""
    big: dict[str, list[str]] = {}
    for name, path in MODULES.items():
        if not name.startswith("server"):
            continue
        rel = path.relative_to(REPO).as_posix()
        text = path.read_text()
        if text.count("\n") > MAX_SERVER_MODULE_LINES:
            big.setdefault(rel, []).append(f"{rel} ({text.count(chr(10))} lines)")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ClassDef) and node.end_lineno - node.lineno + 1 > MAX_SERVER_CLASS_LINES:
                big.setdefault(rel, []).append(f"{rel}:{node.lineno} class {node.name} "
                                               f"({node.end_lineno - node.lineno + 1} lines)")
    return big


def test_no_server_module_over_600_lines_nor_class_over_400():
    big = oversized_server_parts()
    found = [f for rel, fs in big.items() if rel not in LARGE_SERVER_MODULES for f in fs]
    assert not found, "server modules or classes too large:\n" + "\n".join(found)
    assert set(LARGE_SERVER_MODULES) <= set(big), f"no longer too large: {set(LARGE_SERVER_MODULES) - set(big)}"
def test_no_class_over_400_lines_nor_module_over_600_in_the_drivers_plant_and_configuration():
    too_long = []
    for name, path in MODULES.items():
        rel = path.relative_to(REPO).as_posix()
        if not rel.startswith(SPLIT_MODULES):
            continue
        text = path.read_text()
        if len(text.splitlines()) > MAX_MODULE_LINES:
            too_long.append(f"module {rel}: {len(text.splitlines())} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ClassDef) and node.end_lineno - node.lineno + 1 > MAX_CLASS_LINES:
                too_long.append(f"class {node.name} in {rel}: {node.end_lineno - node.lineno + 1} lines")
    assert not too_long, f"over {MAX_CLASS_LINES} lines a class / {MAX_MODULE_LINES} a module: {too_long}"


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
