"""The base of every configuration section: immutable, no unknown keys, no infinite or NaN
number (an infinite radius or pressure passes a "> 0" bound but is impossible)."""
from __future__ import annotations

from pydantic import BaseModel, ConfigDict

__all__ = ["Frozen"]


class Frozen(BaseModel):
    # allow_inf_nan=False for every float field of every section: no field repeats it.
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)
