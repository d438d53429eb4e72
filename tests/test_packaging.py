"""The package installs anywhere: a wheel built from the repository, installed into a fresh
virtual environment outside the repository, checks a trajectory and serves the dashboard and its
default configuration (web/ and config/ shipped as package data, found through importlib.resources)."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import sysconfig
import time
import venv
from pathlib import Path

import httpx
import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """A fresh venv in a temporary directory with only the wheel installed (no repository on its
    path); the dependencies come from the test environment's site-packages through a plain path
    line (nested .pth files, such as an editable install's finder, are not processed there)."""
    root = tmp_path_factory.mktemp("wheel-install")
    wheel_dir = root / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",
                    "-w", str(wheel_dir), str(REPO)], check=True, cwd=root, timeout=300)
    wheels = list(wheel_dir.glob("stewart_console-*.whl"))
    assert len(wheels) == 1, wheels
    env_dir = root / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    (site / "deps-from-test-env.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "-q",
                    str(wheels[0])], check=True, cwd=root, timeout=300)
    return env_dir


def _clean_env() -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PYTHONUNBUFFERED"] = "1"
    return env


def test_wheel_holds_web_and_config(installed):
    py = installed / "bin" / "python"
    out = subprocess.run([str(py), "-c",
                          "import server, control_core.config as c, server.settings as s;"
                          "print(server.__file__); print(c.DEFAULT_CONFIG_PATH); print(s.DEFAULT_WEB_DIR)"],
                         check=True, capture_output=True, text=True, cwd=installed, env=_clean_env()).stdout.split()
    assert all(str(REPO) not in p for p in out), out
    assert Path(out[1]).is_file() and Path(out[1]).name == "platform.toml"
    assert (Path(out[2]) / "index.html").is_file()
    assert (Path(out[2]) / "static" / "vendor" / "uplot" / "uPlot.iife.min.js").is_file()


def test_installed_check_on_a_preset(installed, tmp_path):
    doc = tmp_path / "exp1.json"
    doc.write_text(json.dumps({"preset": "experiment1"}))
    res = subprocess.run([str(installed / "bin" / "stewart-console"), "check", str(doc)],
                         capture_output=True, text=True, cwd=tmp_path, env=_clean_env(), timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "cond" in res.stdout.lower()


def test_installed_serve_gives_dashboard_and_config(installed, tmp_path):
    log_path = tmp_path / "serve.log"
    env = dict(_clean_env(), STEWART_TOKEN="packaging-test-token-0123456789")
    with open(log_path, "wb") as log:
        proc = subprocess.Popen([str(installed / "bin" / "stewart-console"), "serve", "--host", "127.0.0.1",
                                 "--port", "0", "--no-viewer", "--plant", "ideal", "--data", str(tmp_path / "data")],
                                cwd=tmp_path, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        port = None
        deadline = time.monotonic() + 60
        while port is None:
            assert proc.poll() is None, log_path.read_text()
            assert time.monotonic() < deadline, log_path.read_text()
            m = re.search(r"console listening on http://127\.0\.0\.1:(\d+)", log_path.read_text())
            port = int(m.group(1)) if m else None
            time.sleep(0.05)
        url = f"http://127.0.0.1:{port}"
        while True:
            try:
                page = httpx.get(url + "/", timeout=5)
                break
            except httpx.TransportError:
                assert time.monotonic() < deadline, log_path.read_text()
                time.sleep(0.05)
        assert page.status_code == 200 and "<html" in page.text.lower()
        cfg = httpx.get(url + "/api/config", timeout=5)
        assert cfg.status_code == 200
        assert cfg.json()  # the default configuration, found in the installed package
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
