"""Checks that the lock files agree with pyproject.toml (standard library and packaging only).

    python scripts/lockcheck.py            exit 0 when they agree, 1 with the reasons when not
    python scripts/lockcheck.py --digest   print the digest of pyproject.toml's dependency lists
    python scripts/lockcheck.py --build-requires   print the build system's requirements

They agree when each lock records the digest of the dependency lists it was compiled from, every
requirement in pyproject.toml (the build system's included) is pinned (``name==version``) with a version inside its range,
every pin carries at least one sha256, and the console's lock and the test lock pin every package
they share to the same version.
"""

from __future__ import annotations

import hashlib
import json
import re
import sys
import tomllib
from pathlib import Path

try:
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name
except ImportError:  # a bare virtual environment: pip carries the same library
    from pip._vendor.packaging.requirements import Requirement
    from pip._vendor.packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parent.parent
LOCKS = {"requirements.txt": (), "requirements-test.txt": ("test",)}
DIGEST_LINE = re.compile(r"^# pyproject-dependencies-sha256: ([0-9a-f]{64})$", re.M)
PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)(\[[^\]]*\])?==([^\s\\;]+)", re.M)


def pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def project() -> dict:
    return pyproject()["project"]


def build_requires() -> list[str]:
    """What building the project needs: locked too, since it is installed without isolation."""
    return list(pyproject()["build-system"]["requires"])


def digest() -> str:
    p = project()
    lists = {"dependencies": p["dependencies"], "optional": p.get("optional-dependencies", {}),
             "requires-python": p.get("requires-python", ""), "build": build_requires()}
    return hashlib.sha256(json.dumps(lists, sort_keys=True).encode()).hexdigest()


def pins(text: str) -> dict[str, str]:
    return {canonicalize_name(m.group(1)): m.group(3) for m in PIN.finditer(text)}


def unhashed(text: str) -> list[str]:
    """Pins whose requirement block carries no --hash."""
    blocks = re.split(r"\n(?=[A-Za-z0-9])", text)
    return [b.split("==")[0] for b in blocks if PIN.match(b) and "--hash=sha256:" not in b]


def problems() -> list[str]:
    found: list[str] = []
    want = digest()
    p = project()
    locked: dict[str, dict[str, str]] = {}
    for name, extras in LOCKS.items():
        path = ROOT / name
        if not path.exists():
            found.append(f"{name}: missing (run ./scripts/lock)")
            continue
        text = path.read_text()
        m = DIGEST_LINE.search(text)
        if not m or m.group(1) != want:
            found.append(f"{name}: compiled from other dependency lists than pyproject.toml's "
                         f"(recorded {m.group(1)[:12] if m else 'nothing'}, now {want[:12]}); "
                         "run ./scripts/lock")
        locked[name] = have = pins(text)
        found += [f"{name}: {n} has no sha256" for n in unhashed(text)]
        reqs = list(p["dependencies"]) + build_requires()
        for extra in extras:
            reqs += p["optional-dependencies"][extra]
        for spec in reqs:
            r = Requirement(spec)
            key = canonicalize_name(r.name)
            if key not in have:
                found.append(f"{name}: {r.name} ({spec}) is not pinned")
            elif not r.specifier.contains(have[key], prereleases=True):
                found.append(f"{name}: {r.name}=={have[key]} is outside pyproject.toml's "
                             f"range {r.specifier}")
    if len(locked) == 2:
        rt, test = locked["requirements.txt"], locked["requirements-test.txt"]
        found += [f"requirements-test.txt pins {n}=={test.get(n)} but requirements.txt "
                  f"pins {v}" for n, v in rt.items() if test.get(n) != v]
    return found


def main(argv: list[str]) -> int:
    if argv[1:] == ["--digest"]:
        print(digest())
        return 0
    if argv[1:] == ["--build-requires"]:
        print("\n".join(build_requires()))
        return 0
    found = problems()
    for line in found:
        print(line, file=sys.stderr)
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
