"""The text format of streamed targets (control_core/planning/stream_format.py): the default
``x,y,z,alpha,beta,gamma`` in cm and degrees, configurable order, separator, scale and offset;
every garbled datagram refused with the field named."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from control_core.config import ConfigError, config_from_dict, load_config
from control_core.planning.stream_format import MAX_DATAGRAM_BYTES, StreamFormat, StreamFormatError


def test_default_format_reads_cm_and_degrees():
    fmt = StreamFormat.from_config(load_config().stream)
    np.testing.assert_array_equal(fmt.parse(b"1.5,-2,90,3,-4e-1,0.25\n"), [1.5, -2, 90, 3, -0.4, 0.25])


def test_configured_order_separator_scale_and_offset():
    """SimTools-like: metres and radians would need scales; here mm, order roll-pitch-yaw first,
    an ignored channel, blanks as the separator, and z relative to the neutral height."""
    fmt = StreamFormat(("gamma", "beta", "alpha", "-", "x", "y", "z"), " ",
                       (0.1, 0.1, 0.1, 1, 1, 1), (0, 0, 92.65, 0, 0, 0))
    pose = fmt.parse("  3   -2 1 999 10 -20 5 ")
    np.testing.assert_allclose(pose, [1.0, -2.0, 93.15, 1, -2, 3])
    np.testing.assert_allclose(fmt.parse(fmt.format(pose)), pose)


@pytest.mark.parametrize("datagram,match", [
    (b"1,2,3,4,5", "expected 6 fields"),
    (b"1,2,3,4,5,6,7", "expected 6 fields"),
    (b"1,2,nan,4,5,6", "field z"),
    (b"1,2,inf,4,5,6", "field z"),
    (b"1,2,1e999,4,5,6", "not finite"),
    (b"1,2,0x10,4,5,6", "field z"),
    ("1,2,\u0666\u0665,4,5,6".encode(), "not ASCII"),
    (b"1,2,,4,5,6", "field z"),
    (b"\xff\xfe", "not ASCII"),
    (b"1," * 400, "longer than"),
])
def test_garbled_datagrams_are_refused_with_the_field(datagram, match):
    with pytest.raises(StreamFormatError, match=match):
        StreamFormat().parse(datagram)


@pytest.mark.parametrize("stream,match", [
    ({"fields": ["x", "y", "z", "alpha", "beta"]}, "each of"),
    ({"fields": ["x", "x", "z", "alpha", "beta", "gamma"]}, "each of"),
    ({"separator": "."}, "not part of a number"),
    ({"scale": [1, 1, 0, 1, 1, 1]}, "must not be 0"),
    ({"offset": [0, 0, 0]}, "6 finite"),
])
def test_impossible_stream_config_is_refused(stream, match):
    with pytest.raises(ConfigError, match=match):
        config_from_dict({"stream": stream})


@given(st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=6, max_size=6))
def test_format_then_parse_is_identity(values):
    fmt = StreamFormat()
    np.testing.assert_allclose(fmt.parse(fmt.format(values).encode()), values, rtol=1e-15, atol=0)


def test_datagram_limit_is_generous_for_a_pose():
    text = StreamFormat().format([-123456.789012] * 6)
    assert len(text) < MAX_DATAGRAM_BYTES // 2
