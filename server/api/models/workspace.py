"""The API model of the workspace map (docs/API.md "Workspace map")."""
from __future__ import annotations

from pydantic import Field

from .common import _Response


class WorkspaceAxis(_Response):
    """One axis of the map's grid."""

    name: str = Field(description="the pose variable it varies (text): x, y, z, alpha or beta")
    unit: str = Field(description="its unit (text): cm or deg")
    values: list[float] = Field(description="its values, evenly spaced, in the axis' unit (cm or deg)")


class WorkspaceMap(_Response):
    """cond(D), reachability and the smallest load margin over a grid of poses in one plane
    through a pose, with the payload in force (docs/SPEC.md section 14b)."""

    plane: str = Field(description="the plane (text): xy, xz, yz or alpha-beta")
    resolution: int = Field(description="values per axis (count)")
    axes: list[WorkspaceAxis] = Field(description="the first axis (columns) and the second (rows)")
    at: dict[str, float] = Field(description="the pose the plane goes through, x y z cm, alpha beta gamma deg")
    payload_kgf: float = Field(description="total weight of the payload in force, kgf")
    cond_halt: float = Field(description="the halt threshold on cond(D) in force, dimensionless")
    length_range_cm: list[float] = Field(description="the link-length range a reachable pose keeps, cm")
    cond: list[list[float | None]] = Field(
        description="cond(D) per grid pose, dimensionless, rows by the second axis (null: singular or not reachable)")
    reachable: list[list[bool]] = Field(description="every link length within length_range_cm (boolean)")
    margin_min_kgf: list[list[float | None]] = Field(
        description="the smallest push or pull load margin over the six links, kgf (null: not reachable or "
                    "the statics cannot be solved)")
    elapsed_ms: float = Field(description="time the map took to compute, ms")
