"""What every API model shares (docs/API.md): the base classes (strict requests), the core's
literals (states, run statuses, controllers), the pose fields and the error shape."""
from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, create_model

from control_core.runtime.loop import CONTROLLERS, STATES
from control_core.model.pose import POSE_FIELDS, POSE_UNITS
from control_core.runtime.states import RUN_STATUSES

# The core's lists, each defined once there (control_core.runtime.states, control_core.control.laws, control_core.runtime.records).
ConsoleState = Literal[STATES]
RunStatus = Literal[RUN_STATUSES]
Controller = Literal[CONTROLLERS]

#: Each pose field of the API (control_core.model.pose: its name and unit): what it is, with its unit.
POSE_FIELD_TEXT = {name: f"{what}, {POSE_UNITS[name]}" for name, what in zip(
    POSE_FIELDS, ("x of O_P in {B}", "y of O_P in {B}", "z of O_P in {B}", "yaw α about Z_B",
                  "pitch β about the new Y axis", "roll γ about the newest X axis"), strict=True)}


class _Request(BaseModel):
    """A request body: unknown fields, wrong types and non-finite numbers are refused."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class _Response(BaseModel):
    model_config = ConfigDict(extra="ignore")


def _six(what: str, unit: str) -> Any:
    return Field(min_length=6, max_length=6, description=f"{what} of links 1-6, {unit}")


Six = list[float | None]


# --- errors -------------------------------------------------------------------------------------

class ErrorItem(_Response):
    """One thing wrong with a request: what, where, the value, the limit it crosses and its unit."""

    message: str = Field(description="what is wrong and where (text)")
    field: str | None = Field(None, description="the offending field (text), dotted for a nested one "
                                                "(masses.0.weight_kgf); null when about the whole request")
    index: int | None = Field(None, description="sample index (JSON, 0-based), CSV line (1-based, header = 1) or "
                                                "list index (count); null when not about one element")
    value: Any = Field(None, description="the offending value, in `unit` (null when not a JSON value)")
    limit: Any = Field(None, description="the limit it crosses, in `unit` (null when there is none)")
    unit: str | None = Field(None, description="unit of value and limit (text): cm, kgf, s, V/cm, 1/s, "
                                               "dimensionless, samples, characters, count, ...")
    link: int | None = Field(None, description="link number 1-6 when about one link (count)")
    t: float | None = Field(None, description="trajectory time the error is about, s")


class ErrorResponse(_Response):
    """The body of every 4xx answer. `message` and `errors` are always there; `detail` keeps the
    earlier forms: a string (401, 404, 409, 413, 415, 429), an object {message, index, field, ...}
    (an invalid document or value, 422) or FastAPI's list of {loc, msg, type} (a body or
    parameter of the wrong shape, 422)."""

    detail: str | dict[str, Any] | list[dict[str, Any]] = Field(
        description="the reason, as text, as an object with message/index/field/value/limit/unit, or as a list "
                    "of {loc, msg, type} (text)")
    message: str = Field(description="the reason in one line (text)")
    errors: list[ErrorItem] = Field(min_length=1, description="every thing wrong, each with field, index, value, "
                                                              "limit and unit where they apply")


# --- shared objects ---------------------------------------------------------------------------

def _pose_fields(kind: Any, bounds: dict[str, dict] | None = None) -> dict[str, Any]:
    """The six pose fields of a model, typed `kind`, with their descriptions and optional bounds."""
    return {name: (kind, Field(description=text, **(bounds or {}).get(POSE_UNITS[name], {})))
            for name, text in POSE_FIELD_TEXT.items()}


Pose = create_model("Pose", __doc__="Position of O_P in {B} and the Z-Y-X Euler angles (docs/SPEC.md section 3).",
                    __module__=__name__, **_pose_fields(float | None))
