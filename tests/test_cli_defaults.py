"""Settings owns every default of the console: `serve` with no options is exactly `Settings()`
(but for the halt port, which `serve` derives from the console's port), and each option's help
shows the default it gets from there."""
from __future__ import annotations

import argparse

import pytest

from server.commands import emulator, serve
from server.settings import Settings


def _parse(module, argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    module.register(parser.add_subparsers())
    return parser.parse_args(argv)


#: `Settings()` as `serve` fills it in without options: the halt port on the console's port + 1.
SERVE_DEFAULTS = Settings(halt_port=Settings().port + 1)


def test_serve_without_options_is_the_default_settings():
    settings = serve._settings(_parse(serve, ["serve"]), None)
    assert settings == SERVE_DEFAULTS


@pytest.mark.parametrize("argv, halt_port", [([], Settings().port + 1), (["--port", "9000"], 9001),
                                             (["--port", "0"], 0), (["--halt-port", "0"], None),
                                             (["--halt-port", "9100"], 9100)])
def test_the_halt_port_follows_the_console_port_unless_given(argv, halt_port):
    """--port + 1 by default, a free one (0) with --port 0, off (None) with --halt-port 0."""
    assert serve._settings(_parse(serve, ["serve", *argv]), None).halt_port == halt_port


@pytest.mark.parametrize("argv, field, value", [
    (["--port", "0"], "port", 0), (["--no-viewer"], "viewer", False), (["--loop-thread"], "loop_process", False),
    (["--speed", "4"], "sim_speed", 4.0), (["--stream-udp", "4123"], "stream_udp_port", 4123),
    (["--allow-host", "console.lan"], "allowed_hosts", ("console.lan",)), (["--data", "d"], "data_dir", "d"),
    (["--rt-priority", "0"], "rt_priority", 0), (["--plant", "ideal"], "plant", "ideal")])
def test_each_serve_option_reaches_its_settings_field(argv, field, value):
    settings = serve._settings(_parse(serve, ["serve", *argv]), None)
    got = getattr(settings, field)
    assert (str(got) if field == "data_dir" else got) == value
    others = {k: v for k, v in settings.model_dump().items() if k not in (field, "halt_port")}
    assert others == {k: v for k, v in SERVE_DEFAULTS.model_dump().items() if k not in (field, "halt_port")}


def test_an_invalid_option_is_refused_with_its_field_named(caplog):
    assert serve._settings(_parse(serve, ["serve", "--telemetry-hz", "500"]), None) is None
    assert "invalid option telemetry_hz" in caplog.text


def test_the_emulator_real_time_priority_defaults_to_the_loop_s():
    assert _parse(emulator, ["emulator"]).rt_priority == Settings().rt_priority
