"""The I/O link's shared key (docs/PROTOCOL.md §1): where it is found, what is refused, and that
it never shows (logs, errors, configuration dumps); the emulator's start line (key file, real-time
priority)."""
from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from control_core.config import Config, config_from_dict, load_config
from control_core.hardware.udp.emulator import Emulator
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.hardware.udp import KEY_ENV, UdpHardwareDriver, create_key_file, link_key, read_key_file
from control_core.errors import ConfigError

REPO = Path(__file__).resolve().parent.parent
SECRET = "correct horse battery staple 42"


def cfg_with(**udp) -> Config:
    return config_from_dict({"hardware": {"udp": udp}})


def test_the_key_comes_from_the_environment_then_the_config_then_the_file(tmp_path):
    """docs/PROTOCOL.md §1: STEWART_IO_KEY, else [hardware.udp] key, else key_file."""
    f = tmp_path / "io.key"
    f.write_text("key from the file, 0600 only\n")
    f.chmod(0o600)
    cfg = cfg_with(key=SECRET, key_file=str(f))
    assert link_key(cfg, {KEY_ENV: "key from the environment"}) == b"key from the environment"
    assert link_key(cfg, {}) == SECRET.encode()
    assert link_key(cfg_with(key_file=str(f)), {}) == b"key from the file, 0600 only"
    assert link_key(cfg_with(key="", key_file=str(f)), {KEY_ENV: ""}) == b"key from the file, 0600 only"


def test_a_missing_short_or_exposed_key_is_refused_without_showing_it(tmp_path, monkeypatch):
    """closed form: no key anywhere → the error names the three places; a short key (env,
    config, file) or a key file readable by others (mode 0644) is refused; the key itself never
    appears in the message."""
    monkeypatch.setenv("HOME", str(tmp_path))
    with pytest.raises(ConfigError, match=r"STEWART_IO_KEY.*\[hardware.udp\] key or key_file"):
        link_key(Config(), {})
    with pytest.raises(ConfigError, match="5 bytes") as exc:
        link_key(Config(), {KEY_ENV: "short"})
    assert "short" not in str(exc.value).replace("shorter", "")
    with pytest.raises(ConfigError, match="at least 16 bytes") as exc:
        cfg_with(key="fifteen bytes!!")
    assert "fifteen" not in str(exc.value) and "<hidden>" in str(exc.value)
    f = tmp_path / "io.key"
    f.write_text(SECRET)
    f.chmod(0o644)
    with pytest.raises(ConfigError, match=r"accessible by other users \(mode 0644\): chmod 600") as exc:
        read_key_file(f)
    assert SECRET not in str(exc.value)
    f.chmod(0o600)
    assert read_key_file(f) == SECRET.encode()
    f.write_text("too short")
    with pytest.raises(ConfigError, match="9 bytes"):
        read_key_file(f)
    with pytest.raises(ConfigError, match="does not exist"):
        read_key_file(tmp_path / "none")
    with pytest.raises(ValueError, match="at least 16"):
        UdpHardwareDriver("udp://127.0.0.1:9", key=b"short")


def test_the_key_is_never_in_a_dump_or_repr_of_the_configuration():
    """closed form: model_dump (which GET /api/config serves), its JSON and repr leave it out."""
    cfg = cfg_with(key=SECRET)
    assert cfg.hardware.udp.key.get_secret_value() == SECRET
    for text in (str(cfg.model_dump()), cfg.model_dump_json(), repr(cfg), str(cfg)):
        assert SECRET not in text and "key_file" in text
    assert "key" not in cfg.model_dump()["hardware"]["udp"]
    assert load_config().hardware.udp.key is None      # the shipped configuration holds no key


def test_create_key_file_is_private_and_never_overwrites(tmp_path):
    p = create_key_file(tmp_path / "dir" / "io.key")
    assert (p.stat().st_mode & 0o777) == 0o600 and (p.parent.stat().st_mode & 0o777) == 0o700
    assert len(read_key_file(p)) == 64
    with pytest.raises(FileExistsError):
        create_key_file(p)


def test_a_session_logs_nothing_of_the_key(caplog):
    """closed form: a whole session (handshake, commands, a refused forgery) at DEBUG level:
    neither the shared key nor a session key appears in any log record."""
    key = SECRET.encode()
    cfg = Config()
    with caplog.at_level(logging.DEBUG):
        emu = Emulator(cfg, SimulatorDriver(cfg, plant="ideal"), port=0, key=key, lockstep=True).start()
        try:
            with UdpHardwareDriver(emu.url, key=key, timeout=1.0) as d:
                for _ in range(5):
                    assert d.read().valid
                    d.write(np.zeros(6))
                import socket
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.sendto(b"STWP" + bytes(60), ("127.0.0.1", emu.port))
                s.close()
                keys = d._session.keys
        finally:
            emu.stop()
    text = "\n".join(r.getMessage() for r in caplog.records)
    assert "session" in text
    for secret in (SECRET, key.hex(), keys.command.hex(), keys.sensor.hex()):
        assert secret not in text


def run_emulator(tmp_path, *extra) -> str:
    env = dict(os.environ, HOME=str(tmp_path), PYTHONPATH=str(REPO))
    env.pop(KEY_ENV, None)
    out = subprocess.run([sys.executable, "-m", "server.cli", "emulator", "--port", "0", "--duration", "0.3",
                          "--plant", "ideal", *extra], cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout


@pytest.mark.slow
def test_the_emulator_creates_the_default_key_file_and_says_its_priority(tmp_path):
    """`stewart-console emulator` with no key anywhere writes one to the default file (0600) and
    names the file, not the key; its start line says whether it got real-time priority."""
    first = run_emulator(tmp_path)
    path = tmp_path / ".config" / "stewart-console" / "io.key"
    assert f"new key written to {path} (mode 0600)" in first
    key = path.read_text().strip()
    assert key not in first and (path.stat().st_mode & 0o777) == 0o600
    assert ("real-time priority SCHED_FIFO 10" in first
            or "normal priority: SCHED_FIFO 10 refused (needs CAP_SYS_NICE)" in first), first
    second = run_emulator(tmp_path, "--rt-priority", "0")
    assert f"key from {path}" in second and "normal priority (--rt-priority 0)" in second
    assert path.read_text().strip() == key
