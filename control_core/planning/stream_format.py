"""The text format of streamed pose targets (motion-cueing software such as FlyPT Mover or
SimTools sends one UDP datagram per pose, 50-100 per second, in a configurable text format).

Default: ``x,y,z,alpha,beta,gamma`` — cm and degrees, the pose of docs/SPEC.md section 3. The field
order, the separator, and a scale and offset per field are configurable ([stream] in the
config): value_in_console_units = raw × scale + offset. A field named ``-`` is read and ignored
(a sender's extra channel). Parsing is strict: ASCII only, exactly the configured number of
fields, each a finite decimal number, so a garbled datagram is refused rather than followed.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from ..errors import ControlCoreError
from ..model.pose import POSE_FIELDS

__all__ = ["POSE_FIELDS", "StreamFormat", "StreamFormatError", "MAX_DATAGRAM_BYTES"]

POSE_UNITS = ("cm", "cm", "cm", "deg", "deg", "deg")
#: Longest datagram read; a pose in text needs well under 200 bytes.
MAX_DATAGRAM_BYTES = 512
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")


class StreamFormatError(ControlCoreError):
    """A streamed target that cannot be read; the message names the field and the value."""


@dataclass(frozen=True)
class StreamFormat:
    """How one datagram maps to a pose. ``fields``: names in datagram order (each of
    :data:`POSE_FIELDS` exactly once, ``-`` for an ignored field); ``separator``: one or more
    ASCII characters (``" "`` also accepts runs of blanks); ``scale``/``offset``: per pose field,
    in :data:`POSE_FIELDS` order, to cm and degrees."""

    fields: tuple[str, ...] = POSE_FIELDS
    separator: str = ","
    scale: tuple[float, ...] = (1.0,) * 6
    offset: tuple[float, ...] = (0.0,) * 6

    def __post_init__(self) -> None:
        named = [f for f in self.fields if f != "-"]
        if sorted(named) != sorted(POSE_FIELDS):
            raise StreamFormatError(f"stream fields must name each of {', '.join(POSE_FIELDS)} once "
                                    f"('-' for an ignored field), got {list(self.fields)}")
        if not self.separator or not self.separator.isascii() or any(c in self.separator for c in "0123456789.+-eE"):
            raise StreamFormatError(f"stream separator must be ASCII and not part of a number, got {self.separator!r}")
        for name, values in (("scale", self.scale), ("offset", self.offset)):
            if len(values) != 6 or not all(math.isfinite(v) for v in values):
                raise StreamFormatError(f"stream {name} needs 6 finite numbers, got {list(values)}")
        if any(v == 0 for v in self.scale):
            raise StreamFormatError(f"stream scale must not be 0, got {list(self.scale)}")

    @classmethod
    def from_config(cls, stream_cfg) -> "StreamFormat":
        """From the ``[stream]`` table (:class:`control_core.config.StreamConfig`)."""
        return cls(tuple(stream_cfg.fields), stream_cfg.separator, tuple(stream_cfg.scale), tuple(stream_cfg.offset))

    def parse(self, data: bytes | str) -> np.ndarray:
        """One datagram → pose [x, y, z cm, alpha, beta, gamma deg], shape (6,)."""
        if isinstance(data, bytes):
            if len(data) > MAX_DATAGRAM_BYTES:
                raise StreamFormatError(f"datagram of {len(data)} bytes is longer than {MAX_DATAGRAM_BYTES}")
            try:
                text = data.decode("ascii")
            except UnicodeDecodeError:
                raise StreamFormatError("datagram is not ASCII text") from None
        else:
            text = data
            if not text.isascii():
                raise StreamFormatError("target is not ASCII text")
        text = text.strip()
        parts = text.split() if self.separator.strip() == "" else text.split(self.separator)
        if len(parts) != len(self.fields):
            raise StreamFormatError(f"expected {len(self.fields)} fields ({self.separator.join(self.fields)}), "
                                    f"got {len(parts)} in {text[:80]!r}")
        pose = np.empty(6)
        for name, raw in zip(self.fields, parts):
            if name == "-":
                continue
            raw = raw.strip()
            if not _NUMBER.fullmatch(raw):
                raise StreamFormatError(f"field {name}: {raw[:40]!r} is not a decimal number")
            i = POSE_FIELDS.index(name)
            value = float(raw) * self.scale[i] + self.offset[i]
            if not math.isfinite(value):
                raise StreamFormatError(f"field {name}: {raw[:40]!r} is not finite in {POSE_UNITS[i]}")
            pose[i] = value
        return pose

    def format(self, pose_cm_deg) -> str:
        """The datagram text of a pose (cm, degrees): the inverse of :meth:`parse`."""
        out = []
        for name in self.fields:
            if name == "-":
                out.append("0")
                continue
            i = POSE_FIELDS.index(name)
            out.append(repr((float(pose_cm_deg[i]) - self.offset[i]) / self.scale[i]))
        return self.separator.join(out)
