"""Settings owns every default of the console: `serve` with no options is exactly `Settings()`,
and each option's help shows the default it gets from there."""
from __future__ import annotations

import argparse

import pytest

from server.commands import emulator, serve
from server.settings import Settings


def _parse(module, argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    module.register(parser.add_subparsers())
    return parser.parse_args(argv)


def test_serve_without_options_is_the_default_settings():
    settings = serve._settings(_parse(serve, ["serve"]), None)
    assert settings == Settings()


@pytest.mark.parametrize("argv, field, value", [
    (["--port", "0"], "port", 0), (["--no-viewer"], "viewer", False), (["--loop-thread"], "loop_process", False),
    (["--speed", "4"], "sim_speed", 4.0), (["--stream-udp", "4123"], "stream_udp_port", 4123),
    (["--allow-host", "console.lan"], "allowed_hosts", ("console.lan",)), (["--data", "d"], "data_dir", "d"),
    (["--rt-priority", "0"], "rt_priority", 0), (["--plant", "ideal"], "plant", "ideal")])
def test_each_serve_option_reaches_its_settings_field(argv, field, value):
    settings = serve._settings(_parse(serve, ["serve", *argv]), None)
    got = getattr(settings, field)
    assert (str(got) if field == "data_dir" else got) == value
    others = {k: v for k, v in settings.model_dump().items() if k != field}
    assert others == {k: v for k, v in Settings().model_dump().items() if k != field}


def test_an_invalid_option_is_refused_with_its_field_named(caplog):
    assert serve._settings(_parse(serve, ["serve", "--telemetry-hz", "500"]), None) is None
    assert "invalid option telemetry_hz" in caplog.text


def test_the_emulator_real_time_priority_defaults_to_the_loop_s():
    assert _parse(emulator, ["emulator"]).rt_priority == Settings().rt_priority
