"""The locked dependency tree agrees with pyproject.toml (scripts/lockcheck.py), and both set-up
commands install from it: what a fresh clone installs is what was locked, not the newest release
inside a range."""
from __future__ import annotations

import re
import subprocess
import sys

import pytest

from support import REPO

sys.path.insert(0, str(REPO / "scripts"))
import lockcheck  # noqa: E402


def test_the_locks_agree_with_pyproject():
    assert lockcheck.problems() == []


def test_the_check_fails_when_pyproject_asks_for_what_the_lock_does_not_pin(monkeypatch):
    project = lockcheck.project()
    changed = dict(project, dependencies=[*project["dependencies"], "left-pad-for-python>=1"])
    monkeypatch.setattr(lockcheck, "project", lambda: changed)
    found = lockcheck.problems()
    assert any("compiled from other dependency lists" in p for p in found), found
    assert any("left-pad-for-python" in p and "not pinned" in p for p in found), found


def test_the_check_fails_when_a_pin_leaves_its_range(monkeypatch):
    project = lockcheck.project()
    deps = [re.sub(r"^pymodbus\b.*", "pymodbus>=99", d) for d in project["dependencies"]]
    monkeypatch.setattr(lockcheck, "project", lambda: dict(project, dependencies=deps))
    assert any("pymodbus==" in p and "outside pyproject.toml's range" in p for p in lockcheck.problems())


@pytest.mark.parametrize("name", ["requirements.txt", "requirements-test.txt"])
def test_every_pin_is_exact_and_hashed(name):
    text = (REPO / name).read_text()
    pins = lockcheck.pins(text)
    assert len(pins) > 20 and lockcheck.unhashed(text) == []
    assert not re.search(r"^[A-Za-z0-9][\w.-]*\s*(>=|<=|~=|>|<)", text, re.M), "a requirement that is not ==version"


def test_the_set_up_commands_install_the_locks_with_hashes():
    install = (REPO / "scripts/_install.sh").read_text()
    assert "--require-hashes" in install and "--no-deps" in install and "--no-build-isolation" in install
    assert "install_locked requirements.txt" in (REPO / "scripts/start").read_text()
    assert "install_locked requirements-test.txt" in (REPO / "scripts/test").read_text()
    assert "scripts/test" in (REPO / ".ci/run").read_text()


def test_the_lock_check_runs_as_a_command():
    out = subprocess.run([sys.executable, str(REPO / "scripts/lockcheck.py")], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
