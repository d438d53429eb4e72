"""Named operators and their roles (API.md, Security model).

Each person has a name, a role and a bearer token of their own. Roles, each one including the
ones before it:

- ``observer``: reads (and may authenticate; every reading endpoint is open anyway);
- ``operator``: motion (runs, park, engage, move, streams, resetting a halt), acknowledging and
  shelving alarms, taking control;
- ``engineer``: configuration (thresholds, payload, calibration) and taking control from
  another holder by force.

The console token (``STEWART_TOKEN``, the settings' or the generated one) is an engineer's,
named `CONSOLE_USER`: a single user on a bench works as before.

Tokens are issued and revoked by ``stewart-console users`` (server/commands/users.py) and kept
in ``<data>/users.json`` (mode 0600), hashed: only the SHA-256 of each random 32-byte token is
stored; the token itself is printed once, when it is issued. A presented token is hashed and
compared with every stored hash in constant time (`hmac.compare_digest`). The running server
reads the file again whenever it changes, so a token revoked by the command line stops working
at the next request.
"""
from __future__ import annotations

import contextlib
import fcntl
import hashlib
import hmac
import json
import os
import re
import secrets
import threading
import time
from dataclasses import dataclass
from pathlib import Path

ROLES = ("observer", "operator", "engineer")
RANK = {role: i for i, role in enumerate(ROLES)}
USERS_FILE = "users.json"
CONSOLE_USER = "console"
MAX_NAME = 64
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
_FORMAT = 1


class UserError(ValueError):
    """A bad user name, role or an impossible change (the field, value and limit named)."""

    def __init__(self, message: str, field: str, value=None, limit=None):
        super().__init__(message)
        self.field = field
        self.value = value
        self.limit = limit


@dataclass(frozen=True)
class User:
    """Who sent a request: a name and a role (one of ROLES)."""
    name: str
    role: str

    def may(self, role: str) -> bool:
        """Whether this user's role includes ``role``."""
        return RANK[self.role] >= RANK[role]


def token_hash(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8", "surrogateescape")).hexdigest()


def new_token() -> str:
    """A random 32-byte token, URL-safe text."""
    return secrets.token_urlsafe(32)


def check_name(name) -> str:
    shown = name if not isinstance(name, str) or len(name) <= 80 else name[:80] + "…"
    if not isinstance(name, str) or not name:
        raise UserError("name: a user needs a non-empty name", "name", shown, MAX_NAME)
    if len(name) > MAX_NAME:
        raise UserError(f"name: {len(name)} characters, more than the limit of {MAX_NAME}", "name", shown, MAX_NAME)
    if not _NAME.fullmatch(name):
        raise UserError(f"name {shown!r}: letters, digits, '.', '_' and '-' only, starting with a letter or digit",
                        "name", shown)
    if name.lower() == CONSOLE_USER:
        raise UserError(f"name {name!r} is reserved for the console token", "name", shown)
    return name


def check_role(role) -> str:
    if role not in ROLES:
        raise UserError(f"role {role!r} is not one of {', '.join(ROLES)}", "role", str(role)[:80], list(ROLES))
    return role


class UserStore:
    """The users of one data directory (``users.json``): add, revoke, list, authenticate."""

    def __init__(self, data_dir: str | Path):
        self.path = Path(data_dir) / USERS_FILE
        self._lock = threading.Lock()
        self._stamp: tuple | None = None
        self._users: list[dict] = []

    # --- the file ------------------------------------------------------------------------------

    def _load(self) -> list[dict]:
        """The users in the file, read again only when it changed (size, mtime, inode)."""
        try:
            st = self.path.stat()
        except FileNotFoundError:
            self._stamp, self._users = None, []
            return self._users
        stamp = (st.st_mtime_ns, st.st_size, st.st_ino)
        if stamp != self._stamp:
            doc = json.loads(self.path.read_text(encoding="utf-8"))
            users = doc.get("users", []) if isinstance(doc, dict) else []
            self._users = [u for u in users if isinstance(u, dict) and isinstance(u.get("token_sha256"), str)]
            self._stamp = stamp
        return self._users

    def _save(self, users: list[dict]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{USERS_FILE}.{os.getpid()}.tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                json.dump({"format": _FORMAT, "users": users}, fh, indent=1)
                fh.write("\n")
                fh.flush()
                os.fsync(fh.fileno())
            os.chmod(tmp, 0o600)
            os.replace(tmp, self.path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        self._stamp = None

    # --- administration (the command line) ------------------------------------------------------

    @contextlib.contextmanager
    def _exclusive(self):
        """One change at a time, across processes (two administrators adding users at once)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path.with_name(f".{USERS_FILE}.lock"), os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            with self._lock:
                self._stamp = None   # read the file as it is now
                yield
        finally:
            os.close(fd)

    def add(self, name: str, role: str) -> str:
        """Issue a token for a new user; returns the token (stored only as its hash)."""
        check_name(name)
        check_role(role)
        with self._exclusive():
            users = [dict(u) for u in self._load()]
            if any(u.get("name", "").lower() == name.lower() and u.get("revoked") is None for u in users):
                raise UserError(f"name {name!r}: a user of that name exists (revoke it first)", "name", name)
            token = new_token()
            users.append({"name": name, "role": role, "token_sha256": token_hash(token), "created": time.time(),
                          "revoked": None})
            self._save(users)
            return token

    def revoke(self, name: str) -> dict:
        with self._exclusive():
            users = [dict(u) for u in self._load()]
            live = [u for u in users if u.get("name") == name and u.get("revoked") is None]
            if not live:
                shown = name if len(name) <= 80 else name[:80] + "…"
                raise UserError(f"name {shown!r}: no such user (or already revoked)", "name", shown)
            for u in live:
                u["revoked"] = time.time()
            self._save(users)
            return {k: live[0][k] for k in ("name", "role", "created", "revoked")}

    def list(self) -> list[dict]:
        """Every user, revoked ones included: name, role, created, revoked (no hashes)."""
        with self._lock:
            return [{k: u.get(k) for k in ("name", "role", "created", "revoked")} for u in self._load()]

    # --- the server ------------------------------------------------------------------------------

    def authenticate(self, token: str | None) -> User | None:
        """The user whose live token this is, or None. Every stored hash is compared, each in
        constant time; an unreadable file authenticates nobody (it is not the console token)."""
        if not token:
            return None
        digest = token_hash(token).encode()
        try:
            with self._lock:
                users = self._load()
        except (OSError, ValueError):
            return None
        found = None
        for u in users:
            if hmac.compare_digest(digest, u["token_sha256"].encode()) and found is None:
                found = u
        if found is None or found.get("revoked") is not None or found.get("role") not in ROLES:
            return None
        return User(str(found["name"]), found["role"])
