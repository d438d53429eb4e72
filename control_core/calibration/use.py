"""Using a calibration: a document read from a file, the calibrated plant's link model.

A calibration document file (JSON, control_core.calibration.document) is read and validated
here once for every user of a file: ``serve --calibration FILE``, ``experiment --plant
calibrated --calibration FILE`` and the driver URL ``sim:calibrated?file=FILE``. A bad file is a
:class:`CalibrationFileError` naming the file and the field.
"""
from __future__ import annotations

import json
from pathlib import Path

from ..config import ActuatorConfig
from ..errors import ControlCoreError
from .document import CalibrationDocument, DocumentError

__all__ = ["CalibrationFileError", "read_document"]


class CalibrationFileError(ControlCoreError):
    """A calibration document file that cannot be read or is not a valid document (the message
    names the file and the field)."""


def read_document(path: str | Path, act: ActuatorConfig) -> CalibrationDocument:
    """The validated calibration document in the JSON file `path`."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CalibrationFileError(f"calibration file {str(p)!r}: not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationFileError(f"calibration file {str(p)!r}: cannot be read ({exc})") from None
    try:
        obj = json.loads(text)
    except ValueError as exc:
        raise CalibrationFileError(f"calibration file {str(p)!r}: not valid JSON ({exc})") from None
    try:
        return CalibrationDocument.from_json(obj, act)
    except DocumentError as exc:
        raise CalibrationFileError(f"calibration file {str(p)!r}: {exc}") from None
