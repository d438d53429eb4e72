"""What the tests and the benches share: starting a console (console.py) and the I/O unit's
emulators (emulators.py), waiting for a condition with a deadline (wait.py), timing claims
judged against the host's measured scheduling noise (timing.py), the browser (browser.py), the
3D view's client (viewer.py), the loopback wire tap (linkproxy.py) and the property-test
workspace (workspace.py).

Test modules import it as ``support`` (tests/ is on sys.path: pytest puts the directory of
tests/conftest.py there; a bench puts it there itself)."""
from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parent.parent.parent
