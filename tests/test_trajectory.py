"""Trajectory documents, validation, interpolation and r_i(t) (control_core.planning.trajectory)."""
from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control_core.config import load_config
from control_core.errors import NonFiniteInput, TrajectoryError
from control_core.model.kinematics import Geometry, inverse_kinematics, inverse_kinematics_batch
from control_core.planning.trajectory import (
    FIELDS, MAX_DURATION_S, MAX_NAME_CHARS, MAX_PERIODS, MAX_SAMPLES, Trajectory, load_file, parse_csv,
    parse_document, preset,
)

CFG = load_config()
GEOM = Geometry.from_config(CFG)
HEADER = ",".join(FIELDS)


def sample(t, x=0.0, y=0.0, z=80.0, alpha=0.0, beta=0.0, gamma=0.0) -> dict:
    return {"t": t, "x": x, "y": y, "z": z, "alpha": alpha, "beta": beta, "gamma": gamma}


def doc(*samples) -> dict:
    return {"name": "test", "samples": list(samples)}


def deg_pose(x, y, z, a, b, g) -> np.ndarray:
    return np.array([x, y, z, math.radians(a), math.radians(b), math.radians(g)])


# ---- presets: the paper's commands ------------------------------------------------------------

@pytest.mark.parametrize("t", [0.0, 0.37, 1.0, 2.5, 4.99, 5.0])
def test_experiment1_ramp_is_eq48(t):
    """Paper, eq. (48): [0 0 65+6t 0 0 0] for 0 <= t <= 5 s."""
    np.testing.assert_allclose(preset("experiment1").pose_at(t), [0, 0, 65 + 6 * t, 0, 0, 0], atol=1e-12)


@pytest.mark.parametrize("t", [5.01, 5.5, 6.0, 7.0])
def test_experiment1_hold_is_eq48(t):
    """Paper, eq. (48): [0 0 95 0 0 0] for 5 < t <= 6 s (held after the end)."""
    np.testing.assert_allclose(preset("experiment1").pose_at(t), [0, 0, 95, 0, 0, 0], atol=1e-12)


def test_experiment1_duration_and_reference_lengths():
    """Paper, Experiment 1: 6 s; links from 74.68 cm (z = 65) to 101.86 cm (z = 95), r_i = l_i − 74.68."""
    traj = preset("experiment1")
    assert traj.duration == 6.0
    times, r = traj.reference_displacements(GEOM, CFG, 0.01)
    assert times.shape == (601,) and r.shape == (601, 6)
    np.testing.assert_allclose(r[0], 74.6751 - 74.68, atol=1e-4)
    np.testing.assert_allclose(r[500], 101.8645 - 74.68, atol=1e-4)
    np.testing.assert_allclose(r[-1], 101.8645 - 74.68, atol=1e-4)


@pytest.mark.parametrize("t", [0.0, 0.3, 1.0, 1.7, 2.0])
def test_experiment2_is_eq51(t):
    """Paper, eq. (51): [5t 5t 90 −2.5t −5t 5t] (cm, deg) for 0 <= t <= 2 s."""
    np.testing.assert_allclose(preset("experiment2").pose_at(t), deg_pose(5 * t, 5 * t, 90, -2.5 * t, -5 * t, 5 * t),
                               atol=1e-12)


def test_experiment2_starts_at_rest_pose():
    """Paper, Experiment 2: starts at rest at [0 0 90 0 0 0]; lasts 2 s."""
    traj = preset("experiment2")
    assert traj.duration == 2.0
    np.testing.assert_array_equal(traj.pose_at(-1.0), [0, 0, 90, 0, 0, 0])
    np.testing.assert_array_equal(traj.poses[0], [0, 0, 90, 0, 0, 0])


def test_preset_documents_and_unknown_preset():
    """docs/API.md: {"preset": "experiment1"|"experiment2"}; anything else names the field preset."""
    assert parse_document({"preset": "experiment2"}).name == "experiment2"
    assert parse_document({"preset": "experiment1", "name": "mine"}).name == "mine"
    with pytest.raises(TrajectoryError) as e:
        parse_document({"preset": "experiment3"})
    assert e.value.field == "preset" and "experiment3" in str(e.value)
    with pytest.raises(TrajectoryError) as e:
        parse_document({"preset": "experiment1", "speed": 2})
    assert e.value.field == "speed"


# ---- interpolation and sampling ---------------------------------------------------------------

def test_pose_at_interpolates_linearly_and_holds_outside():
    """Closed form: halfway between two samples is their mean; before 0 the first, after the end the last."""
    traj = parse_document(doc(sample(0, z=70), sample(2, x=4, z=90, alpha=10)))
    np.testing.assert_allclose(traj.pose_at(1.0), deg_pose(2, 0, 80, 5, 0, 0), atol=1e-12)
    np.testing.assert_array_equal(traj.pose_at(-5), traj.poses[0])
    np.testing.assert_array_equal(traj.pose_at(50), traj.poses[-1])
    for bad in (math.nan, math.inf):
        with pytest.raises(NonFiniteInput):
            traj.pose_at(bad)


def test_sampled_includes_duration():
    """Closed form: times 0, dt, ..., duration; a duration that is not a multiple of dt is appended."""
    times, poses = preset("experiment1").sampled(0.01)
    assert times.shape == (601,) and times[-1] == 6.0
    np.testing.assert_allclose(np.diff(times), 0.01, atol=1e-12)
    times, poses = preset("experiment1").sampled(0.07)
    assert times[-1] == 6.0 and times[-2] == pytest.approx(85 * 0.07)
    np.testing.assert_array_equal(poses[-1], [0, 0, 95, 0, 0, 0])


@pytest.mark.parametrize("dt", [0.0, -0.01, math.nan, math.inf])
def test_sampled_rejects_bad_dt(dt):
    """Bad input: dt must be a finite period > 0 s."""
    with pytest.raises(ValueError, match="dt"):
        preset("experiment1").sampled(dt)


def test_sampled_refuses_too_many_periods():
    """Bad input: more than MAX_PERIODS control periods is refused, not allocated."""
    with pytest.raises(ValueError, match=str(MAX_PERIODS)):
        preset("experiment1").sampled(6.0 / MAX_PERIODS)


poses_deg = st.tuples(st.floats(-10, 10), st.floats(-10, 10), st.floats(70, 110),
                      st.floats(-15, 15), st.floats(-15, 15), st.floats(-15, 15))


@st.composite
def trajectories(draw):
    n = draw(st.integers(2, 8))
    steps = draw(st.lists(st.floats(1e-3, 2.0), min_size=n - 1, max_size=n - 1))
    t = np.concatenate([[0.0], np.cumsum(steps)])
    samples = [sample(float(t[k]), *draw(poses_deg)) for k in range(n)]
    return parse_document(doc(*samples))


@settings(max_examples=60, deadline=None)
@given(trajectories())
def test_interpolation_at_sample_times_returns_the_sample(traj):
    """Property: pose_at(t_k) is exactly the k-th sample."""
    for k in range(traj.t.shape[0]):
        np.testing.assert_array_equal(traj.pose_at(traj.t[k]), traj.poses[k])


@settings(max_examples=60, deadline=None)
@given(trajectories(), st.floats(0, 1))
def test_interpolation_stays_between_neighbours(traj, w):
    """Property: between two samples every pose variable lies between its two sample values."""
    k = traj.t.shape[0] // 2 - 1
    t = traj.t[k] + w * (traj.t[k + 1] - traj.t[k])
    q = traj.pose_at(t)
    lo = np.minimum(traj.poses[k], traj.poses[k + 1]) - 1e-12
    hi = np.maximum(traj.poses[k], traj.poses[k + 1]) + 1e-12
    assert np.all(q >= lo) and np.all(q <= hi)


@settings(max_examples=40, deadline=None)
@given(trajectories(), st.sampled_from([0.01, 0.05, 0.3]))
def test_reference_displacements_are_ik_minus_retracted(traj, dt):
    """Property (docs/SPEC.md section 10): r_i(t) = l_i(pose(t)) − 74.68 cm at every sampled time."""
    times, r = traj.reference_displacements(GEOM, CFG, dt)
    for k in (0, len(times) // 2, len(times) - 1):
        np.testing.assert_allclose(r[k], inverse_kinematics(GEOM, traj.pose_at(times[k])) - 74.68, atol=1e-10)
    _, poses = traj.sampled(dt)
    np.testing.assert_allclose(r, inverse_kinematics_batch(GEOM, poses) - 74.68, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(trajectories())
def test_document_round_trip(traj):
    """Property: parse_document(to_document()) is the same trajectory (degrees at the interface)."""
    again = parse_document(json.loads(json.dumps(traj.to_document())))
    np.testing.assert_array_equal(again.t, traj.t)
    np.testing.assert_allclose(again.poses, traj.poses, rtol=1e-14, atol=1e-14)
    assert again.name == traj.name


@settings(max_examples=40, deadline=None)
@given(trajectories())
def test_csv_round_trip(traj):
    """Property: the CSV form (repr of each number) parses back to the same trajectory."""
    d = traj.to_document()
    text = HEADER + "\n" + "\n".join(",".join(repr(s[f]) for f in FIELDS) for s in d["samples"]) + "\n"
    again = parse_csv(text)
    np.testing.assert_array_equal(again.t, traj.t)
    np.testing.assert_allclose(again.poses, traj.poses, rtol=1e-14, atol=1e-14)


def test_trajectory_arrays_are_read_only_copies():
    """Property: a Trajectory cannot be changed through its arrays or the arrays it was built from."""
    t = np.array([0.0, 1.0])
    q = np.array([[0, 0, 80, 0, 0, 0], [0, 0, 90, 0, 0, 0]], dtype=float)
    traj = Trajectory("x", t, q)
    q[1, 2] = 500.0
    assert traj.poses[1, 2] == 90.0
    with pytest.raises(ValueError):
        traj.poses[0, 0] = 1.0


# ---- bad JSON documents: typed error naming sample index and field ----------------------------

def expect_error(document, index, field, *words):
    with pytest.raises(TrajectoryError) as e:
        parse_document(document)
    assert e.value.index == index and e.value.field == field, (e.value.index, e.value.field, str(e.value))
    for w in words:
        assert w in str(e.value)
    return e.value


def test_t_not_increasing_names_sample_and_t():
    """Bad input: t must be strictly increasing; the message gives both times."""
    err = expect_error(doc(sample(0), sample(0.3), sample(0.2)), 2, "t", "sample 2", "field t", "strictly increasing")
    assert "0.2 s after 0.3 s" in str(err)
    expect_error(doc(sample(0), sample(0.3), sample(0.3)), 2, "t", "strictly increasing")


def test_t_must_start_at_zero():
    """Bad input: the first sample is at exactly t = 0."""
    expect_error(doc(sample(0.1), sample(1)), 0, "t", "t = 0")


@pytest.mark.parametrize("field", FIELDS[1:])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_values(field, value):
    """Bad input: NaN and ±inf in any field (Python's json accepts NaN/Infinity literals)."""
    s = sample(1.0)
    s[field] = value
    expect_error(doc(sample(0), s), 1, field, "finite")


@pytest.mark.parametrize("value", [True, "1.0", None, [1], {"v": 1}])
def test_non_numbers(value):
    """Bad input: bools, strings, null, lists, objects are not numbers."""
    s = sample(1.0)
    s["z"] = value
    expect_error(doc(sample(0), s), 1, "z", "must be a number")


def test_huge_integer_is_not_finite():
    """Bad input: an integer beyond float range is rejected, not turned into inf later."""
    s = sample(1.0)
    s["x"] = 10 ** 400
    expect_error(doc(sample(0), s), 1, "x", "finite")


def test_missing_and_unknown_fields():
    """Bad input: a missing field and an unknown field (never silently ignored) are named."""
    s = sample(1.0)
    del s["gamma"]
    expect_error(doc(sample(0), s), 1, "gamma", "missing")
    s = sample(1.0)
    s["delta"] = 3
    expect_error(doc(sample(0), s), 1, "delta", "unknown field")
    expect_error({"name": "a", "samples": [sample(0), sample(1)], "extra": 1}, None, "extra", "unknown field")


@pytest.mark.parametrize("beta", [90.0, -90.0, 120.0])
def test_beta_at_90_degrees_is_refused(beta):
    """Bad input (docs/SPEC.md section 3): |beta| >= 90 deg breaks the Z-Y-X representation."""
    expect_error(doc(sample(0), sample(1, beta=beta)), 1, "beta", "90")


def test_sanity_bounds_on_positions_and_angles():
    """Bad input: positions beyond ±1000 cm and yaw/roll beyond ±360 deg are refused."""
    expect_error(doc(sample(0), sample(1, x=1e6)), 1, "x", "sanity bound")
    expect_error(doc(sample(0), sample(1, gamma=400)), 1, "gamma", "sanity bound")


def test_sample_count_limits():
    """Bad input: at least 2 samples (hold = the same pose twice), at most MAX_SAMPLES."""
    expect_error(doc(sample(0)), None, "samples", "at least 2")
    expect_error(doc(), None, "samples", "at least 2")
    too_many = doc(*[sample(0.001 * k) for k in range(MAX_SAMPLES + 1)])
    expect_error(too_many, None, "samples", str(MAX_SAMPLES))
    hold = parse_document(doc(sample(0), sample(10)))
    np.testing.assert_array_equal(hold.pose_at(5.0), hold.poses[0])


def test_duration_limit():
    """Bad input: a trajectory longer than MAX_DURATION_S."""
    expect_error(doc(sample(0), sample(MAX_DURATION_S + 1)), 1, "t", "limit")


def test_document_shape_errors():
    """Bad input: not an object, samples not a list, a sample not an object, a bad name."""
    expect_error([sample(0)], None, None, "JSON object")
    expect_error({"name": "x"}, None, "samples", "missing")
    expect_error({"samples": "abc"}, None, "samples", "list")
    expect_error(doc(sample(0), 5), 1, None, "sample 1")
    expect_error({"name": 3, "samples": [sample(0), sample(1)]}, None, "name")


def test_trajectory_constructor_validates():
    """Bad input: Trajectory(...) built in code is validated like a document."""
    with pytest.raises(TrajectoryError) as e:
        Trajectory("x", [0.0, 1.0, 1.0], np.zeros((3, 6)))
    assert e.value.index == 2 and e.value.field == "t"
    with pytest.raises(TrajectoryError):
        Trajectory("x", [0.0, 1.0], np.zeros((2, 5)))


# ---- CSV ----------------------------------------------------------------------------------------

def test_csv_parses_with_blank_lines_crlf_and_bom():
    """docs/API.md CSV form: header t,x,y,z,alpha,beta,gamma; CRLF, a BOM and blank lines are tolerated."""
    text = "\ufeff" + HEADER + "\r\n0,0,0,65,0,0,0\r\n\r\n5,0,0,95,0,0,0\r\n6,0,0,95,0,0,0\r\n"
    traj = parse_csv(text)
    np.testing.assert_allclose(traj.pose_at(2.5), [0, 0, 80, 0, 0, 0])
    np.testing.assert_allclose(traj.sampled(0.01)[1], preset("experiment1").sampled(0.01)[1], atol=1e-12)


def csv_error(text, line, field, *words):
    with pytest.raises(TrajectoryError) as e:
        parse_csv(text)
    assert e.value.index == line and e.value.field == field, (e.value.index, e.value.field, str(e.value))
    for w in words:
        assert w in str(e.value)


def test_csv_errors_name_line_and_column():
    """Bad input: each CSV error names the line number (header = line 1) and the column."""
    csv_error("t,x,y,z,alpha,beta\n0,0,0,65,0,0\n", 1, None, "header")
    csv_error("", 1, None, "header")
    csv_error(HEADER + "\n0,0,0,65,0,0,0\n1,0,0,abc,0,0,0\n", 3, "z", "line 3", "column z")
    csv_error(HEADER + "\n0,0,0,65,0,0,0\n\n1,0,0,65,0,0\n", 4, "gamma", "line 4", "6 columns")
    csv_error(HEADER + "\n0,0,0,65,0,0,0\n1,0,0,65,0,0,0,9\n", 3, None, "8 columns")
    csv_error(HEADER + "\n0,0,0,65,0,0,0\n1,0,0,nan,0,0,0\n", 3, "z", "not a decimal number")
    csv_error(HEADER + "\n0,0,0,65,0,0,0\n1,1_000,0,65,0,0,0\n", 3, "x", "not a decimal number")
    csv_error(HEADER + "\n0,0,0,65,0,0,0\n0,0,0,65,0,0,0\n", 3, "t", "line 3", "strictly increasing")
    csv_error(HEADER + "\n0.5,0,0,65,0,0,0\n1,0,0,65,0,0,0\n", 2, "t", "t = 0")
    csv_error(HEADER + "\n0,0,0,65,0,0,0\n\n\n1,0,0,65,0,95,0\n", 5, "beta", "line 5")
    csv_error(HEADER + "\n0,0,0,65,0,0,0\n", None, "samples", "at least 2")
    csv_error(HEADER + "\n0,0,0,65,0,0,0\n1,0,0," + "9" * 400 + ",0,0,0\n", 3, "z", "finite")


def test_csv_numbers_are_ascii_digits_only():
    """Bad input: digits of other scripts (Arabic-Indic ٦٥, fullwidth ６５) are not numbers, though
    Python's float() reads them; nothing is stored as 65."""
    for digits in ("\u0666\u0665", "\uff16\uff15", "6\u0665"):
        csv_error(HEADER + "\n0,0,0,65,0,0,0\n1,0,0," + digits + ",0,0,0\n", 3, "z", "ASCII digits")
    csv_error(HEADER + "\n0,0,0,65,0,0,0\n1,0,0,\u00a065,0,0,0\n", 3, "z", "not a decimal number")


@pytest.mark.parametrize("brk", ["\u2028", "\u2029", "\x0c", "\x0b", "\x85", "\x1c", "\r"])
def test_csv_line_ends_are_lf_or_crlf_only(brk):
    """Bad input: U+2028, form feed, a lone CR... are not line ends (str.splitlines() would split
    there): refused with the line and the character's code."""
    text = HEADER + "\n0,0,0,65,0,0,0" + brk + "1,0,0,66,0,0,0\n2,0,0,67,0,0,0\n"
    with pytest.raises(TrajectoryError) as e:
        parse_csv(text)
    assert e.value.index == 2 and f"U+{ord(brk):04X}" in str(e.value)
    assert e.value.value == f"U+{ord(brk):04X}"
    crlf = parse_csv(HEADER + "\r\n0,0,0,65,0,0,0\r\n1,0,0,66,0,0,0\n")
    assert crlf.t.tolist() == [0.0, 1.0]


@pytest.mark.parametrize("name", ["a\ud800", "\udfff", "x\u2028y", "tab\there", "nul\x00", " leading space",
                                  "bidi\u202e", "zero\u200bwidth", "bom\ufeff", "", "   "])
def test_names_refused(name):
    """Bad input: a name with a control, separator, formatting character or a lone surrogate (which
    cannot be stored as UTF-8), or blank; the message is printable (no surrogate in it)."""
    with pytest.raises(TrajectoryError) as e:
        parse_document({"name": name, "samples": [sample(0), sample(1)]})
    assert e.value.field == "name"
    str(e.value).encode("utf-8")


def test_names_accepted_and_the_pattern_is_the_check():
    from control_core.planning.trajectory import NAME_PATTERN, check_name
    for name in ("Exp. 1 — réglage", "試験", "a" * MAX_NAME_CHARS, "x y", "emoji \U0001F600"):
        assert check_name(name) == name
        assert re.fullmatch(NAME_PATTERN, name)
    for name in ("a\ud800", " x", "a\nb"):
        assert not re.fullmatch(NAME_PATTERN, name)
    with pytest.raises(TrajectoryError) as e:
        check_name("a" * (MAX_NAME_CHARS + 1))
    assert (e.value.value, e.value.limit, e.value.unit) == (MAX_NAME_CHARS + 1, MAX_NAME_CHARS, "characters")


def test_configured_limits_apply():
    """[limits.trajectory]: a smaller configured limit applies to documents and CSV alike."""
    from control_core.config import TrajectoryLimits
    small = TrajectoryLimits(max_samples=3, max_duration_s=10.0, max_name_chars=5)
    four = {"name": "ok", "samples": [sample(k) for k in range(4)]}
    with pytest.raises(TrajectoryError) as e:
        parse_document(four, small)
    assert (e.value.field, e.value.value, e.value.limit, e.value.unit) == ("samples", 4, 3, "samples")
    with pytest.raises(TrajectoryError) as e:
        parse_document({"name": "ok", "samples": [sample(0), sample(11)]}, small)
    assert (e.value.index, e.value.field, e.value.limit, e.value.unit) == (1, "t", 10.0, "s")
    with pytest.raises(TrajectoryError) as e:
        parse_document({"name": "toolong", "samples": [sample(0), sample(1)]}, small)
    assert e.value.field == "name"
    assert parse_document(four).t.shape == (4,)


# ---- files ---------------------------------------------------------------------------------------

def test_load_file_by_content(tmp_path):
    """load_file: JSON when it starts with '{', else CSV; the CSV's name is the file's stem."""
    j = tmp_path / "ramp.txt"
    j.write_text(json.dumps(doc(sample(0), sample(1, z=90))))
    assert load_file(j).name == "test"
    c = tmp_path / "ramp2.csv"
    c.write_text(HEADER + "\n0,0,0,80,0,0,0\n1,0,0,90,0,0,0\n")
    traj = load_file(c)
    assert traj.name == "ramp2" and traj.duration == 1.0
    p = tmp_path / "p.json"
    p.write_text('  {"preset": "experiment1"}')
    assert load_file(p).duration == 6.0
    unnamed = tmp_path / "unnamed.json"
    unnamed.write_text(json.dumps({"samples": [sample(0), sample(1)]}))
    assert load_file(unnamed).name == "unnamed"


def test_load_file_errors(tmp_path):
    """Bad input: invalid JSON (with its line), non-UTF-8 bytes, a missing file."""
    bad = tmp_path / "bad.json"
    bad.write_text('{"samples": [\n  {"t": 0,}\n]}')
    with pytest.raises(TrajectoryError, match="line 2"):
        load_file(bad)
    binary = tmp_path / "bin.csv"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(TrajectoryError, match="UTF-8"):
        load_file(binary)
    with pytest.raises(OSError):
        load_file(tmp_path / "missing.csv")
