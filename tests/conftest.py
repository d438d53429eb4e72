"""Fixtures, and the tiers the tests fall in.

Fixtures: a real `stewart-console serve` process on 127.0.0.1 (ephemeral port, data directory in
tmp_path, a known token; started by tests/support/console.py), the browser, and the host's
scheduling noise measured during a test (tests/support/timing.py).

Tiers (markers, declared in pyproject.toml): ``browser`` (drives Chromium), ``realtime`` (a
real console process or a real-time loop), ``timing`` (claims about wall-clock time: run apart from the others,
two modules at a time; implies ``realtime``), ``slow`` (seconds of work: simulation runs, processes
started and awaited). They are given here from what a test uses, not by hand in each module
(REALTIME_FIXTURES, REALTIME_MODULES, TIMING_MODULES); ``slow`` and single ``timing`` tests by
hand. `./scripts/test --fast` runs what has none of them (the unit and property tier)."""
from __future__ import annotations

import secrets
from pathlib import Path

import pytest

from support.console import Console, new_token, serve
from support.dashboard import TOKEN as DASHBOARD_TOKEN
from support.timing import NoiseProbe

#: Fixtures that start a console process or a real-time loop: a test that uses one (directly or
#: through another fixture) is marked ``realtime``.
REALTIME_FIXTURES = frozenset({
    "start_console", "shared_console", "browser_console", "operator_console", "modes_console",
    "halt_port_console", "ideal_console", "fuzz_console", "host_noise", "limits_console",
    "flood_console", "sources_console", "team", "alarms_console", "slowloris_console",
    "arm_console", "handover_console", "arm_dashboard_console",
    "sessions_console", "bounded_console", "records_console", "history_console",
    "stale_console", "cost_console", "layout_console",
})
#: Modules whose tests run a real-time loop, a listener process or sockets on wall-clock deadlines
#: of their own (their own threads and processes, without one of those fixtures).
REALTIME_MODULES = frozenset({
    "test_loop_process", "test_loop_timing", "test_hardware_realtime", "test_halt_port", "test_halt_path",
    "test_stall", "test_supervision", "test_modbus_experiment", "test_modbus_api", "test_io_link_impairment",
    "test_io_link_security", "test_cli_stream", "test_packaging", "test_viewer_guards", "test_ws_caps",
    "test_udp_driver",
})
#: Modules whose claims are about wall-clock time (a latency, a rate, a deadline, a watchdog):
#: marked ``timing`` (and so ``realtime``), they run after the others, two modules at a time, not beside other
#: tests (./scripts/test). A single test elsewhere carries ``@pytest.mark.timing`` by hand, or
#: uses ``host_noise`` (the browser tests' halt banner and lost-connection alarm). The other
#: browser tests but those of the modes page (a stream on its deadlines) assert what the page
#: shows, with generous waits: they run beside other tests.
TIMING_MODULES = frozenset({
    "test_halt_path", "test_halt_port", "test_stall", "test_loop_process", "test_loop_timing",
    "test_hardware_realtime", "test_modbus_experiment", "test_modbus_api", "test_supervision",
    "test_api_persistence", "test_io_link_impairment", "test_io_link_security", "test_viewer_guards",
    "test_ws_caps", "test_udp_driver", "test_api_modes", "test_browser_modes",
    "test_ws_message_limits", "test_modbus_foreign_master", "test_api_stream_sources",
})
#: Fixtures that drive the browser.
BROWSER_FIXTURES = frozenset({"browser"})


def pytest_collection_modifyitems(config, items):
    for item in items:
        names = set(getattr(item, "fixturenames", ()))
        module = item.module.__name__.rpartition(".")[2]
        if names & BROWSER_FIXTURES:
            item.add_marker(pytest.mark.browser)
        timing = module in TIMING_MODULES or "host_noise" in names or item.get_closest_marker("timing") is not None
        if timing and item.get_closest_marker("timing") is None:
            item.add_marker(pytest.mark.timing)
        if timing or names & REALTIME_FIXTURES or module in REALTIME_MODULES:
            item.add_marker(pytest.mark.realtime)


#: A test's expected cost by its markers, in relative units (about seconds on an idle 2-core
#: host): what the scheduling estimate adds up per module (a browser test drives Chromium against
#: a console; a slow one simulates seconds; a realtime one waits on a console process or a loop;
#: the rest are unit and property tests). A test given a time limit of its own above the default
#: (``@pytest.mark.timeout``) declares itself long: a tenth of that limit.
MARKER_COST = (("browser", 8.0), ("slow", 4.0), ("realtime", 2.0))
UNIT_COST = 0.05


def _expected_cost(item) -> float:
    cost = next((cost for name, cost in MARKER_COST if item.get_closest_marker(name) is not None), UNIT_COST)
    limit = item.get_closest_marker("timeout")
    if limit is not None and limit.args:
        cost = max(cost, float(limit.args[0]) / 10.0)
    return cost


class LongestModulesFirst:
    """Orders the selected tests' modules by their expected cost, the costliest first, keeping each
    module's tests in their order (after the marker selection: a hook that runs last).
    pytest-xdist's ``--dist loadfile`` (with ``--no-loadscope-reorder``, ./scripts/test) hands
    the modules out in this order, so the long ones start early and the two workers end close
    together (longest processing time first), instead of one long module
    started last keeping one worker busy while the other idles."""

    @pytest.hookimpl(trylast=True)
    def pytest_collection_modifyitems(self, items) -> None:
        cost: dict[str, float] = {}
        for item in items:
            module = _module_path(item)
            cost[module] = cost.get(module, 0.0) + _expected_cost(item)
        rank = {module: i for i, module in enumerate(cost)}
        items.sort(key=lambda item: (-cost[_module_path(item)], rank[_module_path(item)]))


def _module_path(item) -> str:
    return item.nodeid.partition("::")[0]


def pytest_configure(config):
    config.pluginmanager.register(LongestModulesFirst(), "longest-modules-first")


@pytest.fixture
def token() -> str:
    return new_token()


@pytest.fixture
def start_console(tmp_path, token):
    """Factory: start_console(*args, data_dir=None) -> Console; every console is stopped at the end."""
    consoles: list[Console] = []

    def start(*args: str, data_dir: Path | None = None) -> Console:
        data = data_dir if data_dir is not None else tmp_path / "data"
        console = Console(data, token, list(args), tmp_path / f"console-{len(consoles)}.log")
        consoles.append(console)
        return console

    yield start
    for console in consoles:
        console.stop()


@pytest.fixture(scope="module")
def shared_console(tmp_path_factory):
    """One ideal-plant console for a module of tests that leave no state behind (bad inputs)."""
    base = tmp_path_factory.mktemp("shared-console")
    console = Console(base / "data", secrets.token_urlsafe(24), ["--plant", "ideal", "--no-viewer"],
                      base / "console.log")
    yield console
    console.stop()


@pytest.fixture(scope="module")
def browser(request):
    """Debian's Chromium (Playwright), one per test module, with the module's ``CHROMIUM_ARGS``
    if it sets them (else tests/support/browser.py's)."""
    from support import browser as browser_support

    with browser_support.chromium(getattr(request.module, "CHROMIUM_ARGS", browser_support.CHROMIUM_ARGS)) as b:
        yield b


@pytest.fixture(scope="module")
def browser_console(tmp_path_factory):
    """The dashboard's console for a module of browser tests: a real console on loopback
    (ideal plant, the 3D view on), its base URL; stopped at the end."""
    with serve(tmp_path_factory.mktemp("console-data"), "ideal", DASHBOARD_TOKEN) as (base, _):
        yield base


@pytest.fixture
def host_noise():
    """The reference timer probe running for the whole test (support.timing.NoiseProbe)."""
    with NoiseProbe() as probe:
        yield probe
