"""The API models of making a calibration (docs/API.md "Calibrations"): the request of
POST /api/calibrations and its answer."""
from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from .common import _Request, _Response


class CalibrationRequest(_Request):
    """Exactly one of: ``excitation`` (run the console's standard excitation on the driver in
    use, then identify) or ``run_ids`` (identify from runs already logged)."""

    excitation: Literal["standard"] | None = Field(
        None, description="the excitation to run (text): standard (heave ramps, tilts and offsets, small steps, a "
                          "chirp; docs/SPEC.md section 12b), built for the payload in force")
    run_ids: list[Annotated[str, Field(min_length=1, max_length=200)]] | None = Field(
        None, min_length=1, max_length=20,
        description="identifiers of ended runs whose logs to identify from (text, 1 to 20)")

    @model_validator(mode="after")
    def _one_source(self) -> "CalibrationRequest":
        if (self.excitation is None) == (self.run_ids is None):
            raise ValueError('give exactly one of "excitation" and "run_ids"')
        return self


class CalibrationCreated(_Response):
    id: str = Field(description="identifier of the new calibration (text); follow it with GET /api/calibrations/{id}")
    status: Literal["exciting", "identifying"] = Field(description="its first status (text)")
