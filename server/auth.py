"""Bearer-token authentication of state-changing requests (API.md, Authentication).

Every request that changes state carries ``Authorization: Bearer <token>``, compared in constant
time; halting never needs it (anyone must be able to stop the platform).
"""
from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer


def token_matches(expected: str, presented: str | None) -> bool:
    """Constant-time comparison of the presented token with the console's."""
    if presented is None:
        return False
    return hmac.compare_digest(expected.encode(), presented.encode())


_bearer = HTTPBearer(auto_error=False, scheme_name="console token",
                     description="the console's token: STEWART_TOKEN, the settings', or the one printed at start")


def require_token(request: Request,
                  credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]) -> None:
    """Dependency: 401 unless the request carries the console's bearer token."""
    presented = credentials.credentials if credentials is not None else None
    if not token_matches(request.app.state.token, presented):
        raise HTTPException(
            status_code=status.HTTP_401_UNAUTHORIZED,
            detail="a valid bearer token is required (Authorization: Bearer <token>)",
            headers={"WWW-Authenticate": "Bearer"},
        )


Authorized = Annotated[None, Depends(require_token)]
