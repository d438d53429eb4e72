"""GET /api/workspace/map over HTTP (docs/API.md "Workspace map", docs/SPEC.md section 14b): the
grid's axes and spans, reachability, cond(D) and the smallest load margin as the control core's
statics give them at the same poses, the current pose and the payload in force by default, and
bad plane, at and resolution refused naming the field, the value and the limit."""
from __future__ import annotations

import numpy as np
import pytest

from control_core.config import load_config
from control_core.model.geometry import condition_numbers
from control_core.model.hydraulics import load_margins
from control_core.model.kinematics import Geometry, inverse_kinematics, length_range
from control_core.model.pose import pose_from_api
from control_core.model.statics import Payload, StaticsModel, static_forces
from support.runs import unbalanced_document

CFG = load_config()
GEOM = Geometry.from_config(CFG)
STROKE = CFG.links.max_length_cm - CFG.links.min_length_cm


@pytest.fixture
def client(shared_console):
    with shared_console.client() as c:
        yield c


def expected_at(pose_deg, payload: Payload) -> tuple[bool, float, float]:
    """Reachable, cond(D) and the smallest load margin at one pose, from the core's single-pose statics."""
    q = pose_from_api(pose_deg)
    lo, hi = length_range(CFG.links)
    lengths = inverse_kinematics(GEOM, q)
    res = static_forces(StaticsModel.build(CFG, GEOM, payload), q)
    push, pull = load_margins(res.f_p, CFG.actuator)
    cond = float(condition_numbers(res.D[None])[0])
    return bool(((lengths >= lo) & (lengths <= hi)).all()), cond, float(np.minimum(push, pull).min())


@pytest.mark.parametrize("plane,names,spans", [
    ("xy", ("x", "y"), ((-1.2 * STROKE, 1.2 * STROKE), (-1.2 * STROKE, 1.2 * STROKE))),
    ("xz", ("x", "z"), ((-1.2 * STROKE, 1.2 * STROKE), (92.65 - 0.75 * STROKE, 92.65 + 0.75 * STROKE))),
    ("yz", ("y", "z"), ((-1.2 * STROKE, 1.2 * STROKE), (92.65 - 0.75 * STROKE, 92.65 + 0.75 * STROKE))),
    ("alpha-beta", ("alpha", "beta"), ((-60, 60), (-60, 60))),
])
def test_each_plane_agrees_with_the_core_statics(client, plane, names, spans):
    at = [1.0, -2.0, 95.0, 3.0, -2.0, 4.0]
    r = client.get("/api/workspace/map", params={"plane": plane, "at": ",".join(map(str, at)), "resolution": 21})
    assert r.status_code == 200, r.text
    m = r.json()
    assert m["plane"] == plane and m["resolution"] == 21
    assert [a["name"] for a in m["axes"]] == list(names)
    assert [a["unit"] for a in m["axes"]] == ["deg" if n in ("alpha", "beta") else "cm" for n in names]
    for axis, (lo, hi) in zip(m["axes"], spans):
        assert len(axis["values"]) == 21
        assert axis["values"][0] == pytest.approx(lo) and axis["values"][-1] == pytest.approx(hi)
    assert m["payload_kgf"] == 0.0 and m["cond_halt"] == CFG.safety.cond_halt
    assert len(m["cond"]) == len(m["reachable"]) == len(m["margin_min_kgf"]) == 21
    reach = np.array(m["reachable"])
    assert reach.any() and not reach.all()
    fields = ["x", "y", "z", "alpha", "beta", "gamma"]
    for j, i in [(10, 10), (3, 17), (15, 5), (0, 0), (20, 20)]:
        pose = list(at)
        pose[fields.index(names[0])] = m["axes"][0]["values"][i]
        pose[fields.index(names[1])] = m["axes"][1]["values"][j]
        reachable, cond, margin = expected_at(pose, Payload())
        assert m["reachable"][j][i] is reachable
        if reachable:
            assert m["cond"][j][i] == pytest.approx(cond, abs=0.01)
            assert m["margin_min_kgf"][j][i] == pytest.approx(margin, abs=0.01)
        else:
            assert m["cond"][j][i] is None and m["margin_min_kgf"][j][i] is None


def test_the_default_is_the_current_pose_and_the_payload_in_force(client):
    state = client.get("/api/state").json()
    assert client.put("/api/payload", json=unbalanced_document()).status_code == 200
    try:
        m = client.get("/api/workspace/map").json()
        assert m["payload_kgf"] == pytest.approx(150.0) and m["plane"] == "xy" and m["resolution"] == 60
        assert m["at"] == pytest.approx(state["pose"], abs=1e-6)
        heavy = client.get("/api/workspace/map", params={"at": "0,0,92.65,0,0,0", "resolution": 10}).json()
        again = client.get("/api/workspace/map", params={"at": "0,0,92.65,0,0,0", "resolution": 10}).json()
        assert {**heavy, "elapsed_ms": 0} == {**again, "elapsed_ms": 0}   # nothing random
    finally:
        assert client.put("/api/payload", json={"masses": []}).status_code == 200
    # the bare platform's map differs: the payload is the one in force
    light = client.get("/api/workspace/map", params={"at": "0,0,92.65,0,0,0", "resolution": 10}).json()
    assert light["payload_kgf"] == 0.0 and light["margin_min_kgf"] != heavy["margin_min_kgf"]


@pytest.mark.parametrize("params,field,value,limit", [
    ({"plane": "xw"}, "plane", "xw", ["xy", "xz", "yz", "alpha-beta"]),
    ({"plane": ""}, "plane", "", ["xy", "xz", "yz", "alpha-beta"]),
    ({"resolution": 9}, "resolution", 9, 10),
    ({"resolution": 201}, "resolution", 201, 200),
    ({"at": "0,0,92"}, "at", "0,0,92", 6),
    ({"at": "0,0,92,0,0,0,0"}, "at", "0,0,92,0,0,0,0", 6),
    ({"at": "0,0,abc,0,0,0"}, "at.z", "abc", None),
    ({"at": "0,0,nan,0,0,0"}, "at.z", "nan", None),
    ({"at": "0,0,92,0,0,inf"}, "at.gamma", "inf", None),
    ({"at": "0,0,1e400,0,0,0"}, "at.z", "1e400", None),
    ({"at": "0x10,0,92,0,0,0"}, "at.x", "0x10", None),
    ({"at": "1_0,0,92,0,0,0"}, "at.x", "1_0", None),
    ({"at": ",,,,,"}, "at.x", "", None),
    ({"at": ""}, "at", "", 6),
    ({"at": "0,0,92,0,0,0\x00"}, "at.gamma", "0\x00", None),
    ({"plane": "XY"}, "plane", "XY", ["xy", "xz", "yz", "alpha-beta"]),
    ({"resolution": -1}, "resolution", -1, 10),
    ({"at": "0,0,92,0,90,0"}, "at.beta", 90.0, 90.0),
    ({"at": "5000,0,92,0,0,0"}, "at.x", 5000.0, 1000.0),
])
def test_bad_inputs_name_the_field_value_and_limit(client, params, field, value, limit):
    r = client.get("/api/workspace/map", params=params)
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["message"].startswith(field.split(".")[0])
    one = body["errors"][0]
    assert one["field"] == field and one["value"] == value and one["limit"] == limit
    assert r.json()["message"]


def test_a_long_pose_is_refused_without_echoing_all_of_it(client):
    r = client.get("/api/workspace/map", params={"at": "1" * 5000})
    assert r.status_code == 422 and len(r.json()["message"]) < 300


def test_spaces_around_the_numbers_are_read(client):
    spaced = client.get("/api/workspace/map", params={"at": " 0, 0, 92.65 ,0,0, 0", "resolution": 10}).json()
    plain = client.get("/api/workspace/map", params={"at": "0,0,92.65,0,0,0", "resolution": 10}).json()
    assert spaced["at"] == plain["at"] and spaced["cond"] == plain["cond"]


def test_a_resolution_that_is_not_a_number_is_refused(client):
    r = client.get("/api/workspace/map", params={"resolution": "many"})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "resolution"
    assert r.json()["errors"][0]["value"] == "many"


def _cell(m, a: float, b: float) -> tuple[int, int]:
    """(row, column) of the grid values a (first axis) and b (second axis)."""
    i = int(np.argmin(np.abs(np.array(m["axes"][0]["values"]) - a)))
    j = int(np.argmin(np.abs(np.array(m["axes"][1]["values"]) - b)))
    assert m["axes"][0]["values"][i] == pytest.approx(a) and m["axes"][1]["values"][j] == pytest.approx(b)
    return j, i


def test_the_neutral_pose_is_admissible_and_far_poses_are_not_reachable(client):
    """Through the neutral pose (0, 0, 92.65 cm, mid-stroke, config motion.neutral_pose): its own
    cell is reachable, below the halt threshold and with margin; the xy corners (±60 cm) and the
    xz row at the span's top (z = 130.15 cm) are out of stroke."""
    xy = client.get("/api/workspace/map", params={"at": "0,0,92.65,0,0,0", "resolution": 21}).json()
    j, i = _cell(xy, 0.0, 0.0)
    assert xy["reachable"][j][i] is True
    assert 1 < xy["cond"][j][i] < xy["cond_halt"] and xy["margin_min_kgf"][j][i] > 0
    for a, b in [(-60, -60), (-60, 60), (60, -60), (60, 60)]:
        j, i = _cell(xy, a, b)
        assert xy["reachable"][j][i] is False and xy["cond"][j][i] is None
    xz = client.get("/api/workspace/map", params={"plane": "xz", "at": "0,0,92.65,0,0,0", "resolution": 21}).json()
    assert not any(xz["reachable"][-1]) and all(v is None for v in xz["margin_min_kgf"][-1])


@pytest.mark.parametrize("z,reachable", [(65.0, True), (64.0, False)])
def test_reachability_at_the_retracted_end(client, z, reachable):
    """Paper: l_i = 74.68 cm at z = 65 cm, the fully retracted length (docs/SPEC.md section 2, with
    links.length_tolerance_cm 0.01 cm): the centre of the xy plane through z = 65 cm is reachable,
    1 cm lower it is not."""
    m = client.get("/api/workspace/map", params={"at": f"0,0,{z},0,0,0", "resolution": 21}).json()
    j, i = _cell(m, 0.0, 0.0)
    assert m["reachable"][j][i] is reachable
    lengths = inverse_kinematics(GEOM, pose_from_api([0, 0, z, 0, 0, 0]))
    assert np.all(np.abs(lengths - 74.68) < 0.01) if reachable else np.all(lengths < 74.68 - 0.5)


@pytest.mark.parametrize("plane,resolution", [("xw", 20), ("xy", 9), ("xy", 201)])
def test_the_core_refuses_a_plane_or_resolution_out_of_range(plane, resolution):
    from control_core.safety.workspace import workspace_map
    with pytest.raises(ValueError, match="plane" if plane == "xw" else "resolution"):
        workspace_map(CFG, GEOM, None, list(CFG.motion.neutral_pose), plane, resolution)


def test_a_singular_force_system_has_no_cond_or_margin():
    """The kernel's singular branch (docs/SPEC.md section 14b): a force system that cannot be
    solved (D all zeros) gives cond(D) infinite and the margin NaN, null in the JSON, while a
    regular one (D the identity, cond 1) gives numbers."""
    from control_core.safety.workspace import cond_and_margin
    D = np.zeros((2, 6, 6))
    D[0] = np.eye(6)
    p = np.ones((2, 6))
    cond, margin = cond_and_margin(CFG, D, p, np.array([False, False]))
    assert cond[0] == pytest.approx(1.0) and np.isinf(cond[1])
    assert np.isfinite(margin[0]) and np.isnan(margin[1])


def test_maps_at_once_beyond_the_gate_are_refused_with_retry_after(shared_console):
    """Six 200 × 200 maps asked at once: each is either computed or refused with 429 and
    Retry-After (the map's own gate, docs/API.md), never an error or a hang."""
    from concurrent.futures import ThreadPoolExecutor

    def one(_):
        with shared_console.client(timeout=60) as c:
            return c.get("/api/workspace/map", params={"at": "0,0,92.65,0,0,0", "resolution": 200})

    with ThreadPoolExecutor(6) as pool:
        answers = list(pool.map(one, range(6)))
    assert {r.status_code for r in answers} <= {200, 429}
    assert any(r.status_code == 200 for r in answers)
    for r in answers:
        if r.status_code == 429:
            assert r.headers["Retry-After"] == "2" and "workspace maps" in r.json()["message"]
        else:
            assert len(r.json()["cond"]) == 200
