"""Pages of the list endpoints (GET /api/trajectories, /api/runs, /api/experiments): ``limit``
and ``offset`` query parameters, newest first, a bounded page size, and the number of items
there are in all in the ``X-Total-Count`` header, so that a list costs at most one page
whatever the history holds."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Query, Response

#: Items of a page when the request does not say.
DEFAULT_LIMIT = 100
#: Most items of one page.
MAX_LIMIT = 1000
#: Largest offset accepted (more than any console stores).
MAX_OFFSET = 2 ** 31 - 1
TOTAL_HEADER = "X-Total-Count"


@dataclass(frozen=True)
class Page:
    limit: int
    offset: int


async def _page(limit: Annotated[int, Query(ge=1, le=MAX_LIMIT, description=(
                    f"at most this many items, newest first, 1..{MAX_LIMIT} (dimensionless; default "
                    f"{DEFAULT_LIMIT}); the header {TOTAL_HEADER} says how many there are in all"))] = DEFAULT_LIMIT,
                offset: Annotated[int, Query(ge=0, le=MAX_OFFSET, description=(
                    "skip this many of the newest items first (dimensionless; default 0)"))] = 0) -> Page:
    # A coroutine: a plain function would be sent to the thread pool (see deps.py).
    return Page(limit, offset)


PageDep = Annotated[Page, Depends(_page)]

#: The ``responses`` entry of a paged list's 200 (its header documented).
PAGED_200 = {200: {"description": "one page of the list, newest first",
                   "headers": {TOTAL_HEADER: {"description": "number of items in the whole list (dimensionless)",
                                              "schema": {"type": "integer", "minimum": 0}}}}}


def set_total(response: Response, total: int) -> None:
    """Say in the response how many items the whole list has."""
    response.headers[TOTAL_HEADER] = str(int(total))
