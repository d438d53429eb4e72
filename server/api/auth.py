"""Bearer-token authentication of state-changing requests (docs/API.md, Authentication).

Every request that changes state carries ``Authorization: Bearer <token>``, compared in constant
time; halting never needs it (anyone must be able to stop the platform). The token names who sends
the request (server/persistence/users.py): the console token is the engineer `CONSOLE_USER`, every other one a
named user of ``<data>/users.json``. Each command needs a role (`Observer`, `Operator`,
`Engineer`: 403 naming the role needed), and those that move the platform or change what it
does need control as well (their handlers ask server/operation/control.py: 409 naming the holder). The user is put in the request's scope (`USER_SCOPE_KEY`) for the journal.

Repeated failures from one client are slowed down (`FailureThrottle`): after a few, each 401 is
answered only after a delay that doubles up to a ceiling, waited on the event loop (no thread is
held, nothing else waits: not the halt, not the other clients, not this client's requests that
carry the right token); a client with too many such answers pending gets 429 at once. They are
journaled as they escalate.
"""
from __future__ import annotations

import asyncio
import hmac
import time
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from ..persistence.journal import USER_SCOPE_KEY  # where the user's name and role go in the ASGI scope
from ..persistence.users import CONSOLE_USER, User


def user_of_token(app, presented: str | None) -> User | None:
    """The user a token names: the console token's engineer, a live named user, or None."""
    if presented is None:
        return None
    if token_matches(app.state.token, presented):
        return User(CONSOLE_USER, "engineer")
    users = getattr(app.state, "users", None)
    return users.authenticate(presented) if users is not None else None


def token_matches(expected: str, presented: str | None) -> bool:
    """Constant-time comparison of the presented token with the console's."""
    if presented is None:
        return False
    return hmac.compare_digest(expected.encode(), presented.encode("utf-8", "surrogateescape"))


class FailureThrottle:
    """Per-client slow-down of failed authentications.

    free : failures answered at once; after them the delay starts at ``first_delay_s`` and
        doubles per failure up to ``max_delay_s`` (s).
    forget_s : a client without failures for this long starts afresh (s).
    max_pending : delayed answers a client may have waiting; beyond them 429 at once.
    """

    def __init__(self, free: int = 3, first_delay_s: float = 0.25, max_delay_s: float = 8.0,
                 forget_s: float = 300.0, max_pending: int = 8, max_clients: int = 10_000):
        self.free = free
        self.first_delay_s = first_delay_s
        self.max_delay_s = max_delay_s
        self.forget_s = forget_s
        self.max_pending = max_pending
        self.max_clients = max_clients
        self._clients: dict[str, list] = {}  # client → [failures, last failure (monotonic), pending]

    def failures(self, client: str) -> int:
        entry = self._clients.get(client)
        if entry is None or time.monotonic() - entry[1] > self.forget_s:
            return 0
        return entry[0]

    def succeeded(self, client: str) -> None:
        entry = self._clients.get(client)
        if entry is not None and entry[2] == 0:
            del self._clients[client]

    def failed(self, client: str) -> tuple[int, float | None]:
        """Count a failure: (failures so far, delay before answering in s, or None: answer 429 now)."""
        now = time.monotonic()
        entry = self._clients.get(client)
        if entry is None or now - entry[1] > self.forget_s:
            if len(self._clients) >= self.max_clients:
                self._forget(now)
            entry = self._clients[client] = [0, now, entry[2] if entry else 0]
        entry[0] += 1
        entry[1] = now
        if entry[0] <= self.free:
            return entry[0], 0.0
        if entry[2] >= self.max_pending:
            return entry[0], None
        return entry[0], min(self.max_delay_s, self.first_delay_s * 2 ** (entry[0] - self.free - 1))

    def _forget(self, now: float) -> None:
        for key in [k for k, e in self._clients.items() if now - e[1] > self.forget_s or e[2] == 0]:
            del self._clients[key]

    async def wait(self, client: str, delay: float) -> None:
        entry = self._clients.setdefault(client, [0, time.monotonic(), 0])
        entry[2] += 1
        try:
            await asyncio.sleep(delay)
        finally:
            entry[2] -= 1


_bearer = HTTPBearer(auto_error=False, scheme_name="console token",
                     description="the console's token: STEWART_TOKEN, the settings', or the one shown at start")

_UNAUTHORIZED = "a valid bearer token is required (Authorization: Bearer <token>)"


async def require_token(request: Request,
                        credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]) -> User:
    """Dependency: the user of the request's bearer token; 401 unless it is the console's or a
    live named user's (slowed down after repeated failures, 429 when too many are pending)."""
    presented = credentials.credentials if credentials is not None else None
    throttle: FailureThrottle | None = getattr(request.app.state, "auth_throttle", None)
    client = request.client.host if request.client is not None else "?"
    user = user_of_token(request.app, presented)
    if user is not None:
        if throttle is not None:
            throttle.succeeded(client)
        request.scope[USER_SCOPE_KEY] = {"name": user.name, "role": user.role}
        return user
    if throttle is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, detail=_UNAUTHORIZED, headers={"WWW-Authenticate": "Bearer"})
    count, delay = throttle.failed(client)
    journal = getattr(request.app.state, "journal", None)
    if journal is not None and count > throttle.free and (count & (count - 1)) == 0:
        journal.record("refused", "rest", f"{count} failed authentications from {client}: answers slowed down",
                       {"client": client, "failures": count, "delay_s": delay})
    if delay is None:
        raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS,
                            detail=f"too many failed authentications from {client} are being answered; "
                                   f"retry in {throttle.max_delay_s:g} s with the right token",
                            headers={"Retry-After": str(int(throttle.max_delay_s))})
    if delay > 0:
        await throttle.wait(client, delay)
    raise HTTPException(status.HTTP_401_UNAUTHORIZED, detail=_UNAUTHORIZED, headers={"WWW-Authenticate": "Bearer"})


Authorized = Annotated[User, Depends(require_token)]

_WHAT_ROLE = {"observer": "reading", "operator": "motion and alarms", "engineer": "configuration"}


def require_role(role: str):
    """Dependency factory: the authenticated user, 403 unless their role includes ``role``."""
    async def dependency(request: Request, user: Authorized) -> User:
        if not user.may(role):
            what = request.scope.get("route")
            name = getattr(what, "name", None)
            doing = name.replace("_", " ") if name else f"{request.method} {request.url.path}"
            raise HTTPException(status.HTTP_403_FORBIDDEN, detail={
                "message": f"{doing} needs the {role} role ({_WHAT_ROLE[role]}); {user.name} is "
                           f"{'an' if user.role[0] in 'aeiou' else 'a'} {user.role}",
                "field": "role", "value": user.role, "limit": role})
        return user
    return dependency


Observer = Annotated[User, Depends(require_role("observer"))]
Operator = Annotated[User, Depends(require_role("operator"))]
Engineer = Annotated[User, Depends(require_role("engineer"))]
#: Motion, thresholds, payload: the handler also asks `ControlAuthority.require` (server/operation/control.py)
#: once its body is valid, so a refused request takes no control.
