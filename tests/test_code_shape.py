"""The shape of the code, read with `ast`: in control_core/ and server/ no function longer than 60
lines, no class longer than 400, no module longer than 600, no import cycle between their modules
(imports inside functions count too); at most 10 modules directly under control_core/ (the rest in
sub-packages that show the architecture); and the network only under control_core/hardware/'s
transports: everything else in the core never imports the server, viser or the network."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("control_core", "server")
MAX_FUNCTION_LINES = 60
MAX_CLASS_LINES = 400
MAX_MODULE_LINES = 600
MAX_CORE_TOP_LEVEL_MODULES = 10
# The transports to real I/O units: the only part of the core that may open a socket.
TRANSPORTS = ("control_core.hardware.udp", "control_core.hardware.modbus")
NETWORK = {"server", "viser", "fastapi", "socket", "socketserver", "select", "selectors", "asyncio", "uvicorn",
           "httpx", "http.client", "http.server", "urllib.request", "websockets", "pymodbus", "ssl"}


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


def long_nodes(kinds, limit: int) -> list[str]:
    found = []
    for path in MODULES.values():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, kinds) and node.end_lineno - node.lineno + 1 > limit:
                rel = path.relative_to(REPO).as_posix()
                found.append(f"{rel}:{node.lineno} {node.name} ({node.end_lineno - node.lineno + 1} lines)")
    return found


def test_no_class_longer_than_400_lines():
    found = long_nodes(ast.ClassDef, MAX_CLASS_LINES)
    assert not found, "classes longer than 400 lines:\n" + "\n".join(found)


def test_no_module_longer_than_600_lines():
    found = [f"{p.relative_to(REPO).as_posix()} ({n} lines)" for p in MODULES.values()
             if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES]
    assert not found, "modules longer than 600 lines:\n" + "\n".join(found)


def test_at_most_10_modules_directly_under_control_core():
    top = sorted(p.name for p in (REPO / "control_core").glob("*.py") if p.name != "__init__.py")
    assert len(top) <= MAX_CORE_TOP_LEVEL_MODULES, top


def test_the_sub_packages_exist_and_are_packages():
    """The layout docs/ARCHITECTURE.md draws: every folder of the core is a package."""
    for folder in (REPO / "control_core").rglob("*"):
        if folder.is_dir() and folder.name != "__pycache__":
            assert (folder / "__init__.py").is_file(), folder


CORE_OUTSIDE_TRANSPORTS = sorted(n for n in MODULES if n.startswith("control_core")
                                 and not any(n == t or n.startswith(t + ".") for t in TRANSPORTS))


@pytest.mark.parametrize("module", CORE_OUTSIDE_TRANSPORTS)
def test_the_core_imports_no_server_viser_or_network_outside_its_transports(module):
    tree = ast.parse(MODULES[module].read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level:
            names.add(node.module or "")
    found = sorted(n for n in names if any(n == f or n.startswith(f + ".") for f in NETWORK))
    assert not found, f"{module} imports {found}"
