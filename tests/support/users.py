"""Named users of a console's data directory, through the `stewart-console users` command."""
from __future__ import annotations

import subprocess
import sys

from support import REPO


def users_cli(data, *args: str) -> subprocess.CompletedProcess:
    """`stewart-console users ARGS --data DATA`, its output captured."""
    return subprocess.run([sys.executable, "-m", "server.cli", "users", *args, "--data", str(data)], cwd=REPO,
                          capture_output=True, text=True, timeout=60)


def add_user(data, name: str, role: str) -> str:
    """Add a user; its token (the last word of the command's output)."""
    out = users_cli(data, "add", name, "--role", role)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()[-1]


def bearer(token: str) -> dict:
    return {"Authorization": f"Bearer {token}"}
