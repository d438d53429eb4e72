"""The names of the API (states, run statuses, controllers, pose fields) are defined once in the
control core; the server's models, the store and GET /api/config derive them from there, and the
dashboard reads them from /api/config instead of spelling them out."""
from __future__ import annotations

import re
import typing
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from control_core.runtime import loop, states as vocabulary
from control_core.planning.trajectory import FIELDS
from server import persistence as store
from server.api.models import common, motion, runs
from server.app import create_app
from server.settings import Settings

REPO = Path(__file__).resolve().parent.parent
JS = REPO / "web" / "static" / "js"


def test_the_models_take_their_lists_from_the_core():
    assert typing.get_args(common.ConsoleState) == loop.STATES
    assert typing.get_args(common.RunStatus) == vocabulary.RUN_STATUSES
    assert typing.get_args(common.Controller) == loop.CONTROLLERS
    for model in (common.Pose, motion.TargetPose):
        assert tuple(model.model_fields) == loop.POSE_NAMES, model.__name__
    assert tuple(runs.TrajectorySample.model_fields) == FIELDS == ("t",) + loop.POSE_NAMES
    assert runs.TRAJECTORY_CSV_HEADER == ",".join(FIELDS)
    assert store.ACTIVE_STATUSES + store.FINAL_STATUSES == vocabulary.RUN_STATUSES


def test_the_core_lists_are_consistent():
    assert set(loop.ACTIVE_STATES) <= set(loop.STATES)
    assert set(loop.START_STATES) <= set(loop.STATES) and set(vocabulary.STREAM_START_STATES) <= set(loop.STATES)
    assert set(vocabulary.TRACKING_STATES) <= set(loop.ACTIVE_STATES)
    assert set(vocabulary.RUN_STATUSES) - {"interrupted"} <= set(loop.STATES)


def test_a_target_pose_keeps_its_bounds_and_units():
    ok = dict(x=0, y=0, z=70, alpha=0, beta=0, gamma=0)
    assert motion.TargetPose(**ok).z == 70.0
    for field, bad in (("x", 501), ("gamma", -181), ("beta", float("nan"))):
        with pytest.raises(ValueError, match=field):
            motion.TargetPose(**{**ok, field: bad})
    with pytest.raises(ValueError, match="z"):
        motion.TargetPose(**{k: v for k, v in ok.items() if k != "z"})
    schema = motion.TargetPose.model_json_schema()["properties"]
    assert schema["alpha"]["maximum"] == 180 and schema["alpha"]["description"].endswith("deg")
    assert schema["x"]["minimum"] == -500 and schema["x"]["description"].endswith("cm")


def test_get_config_gives_the_vocabulary(tmp_path):
    settings = Settings(data_dir=tmp_path / "data", plant="ideal", viewer=False, loop_process=False,
                        rt_priority=0, token="t" * 16)
    with TestClient(create_app(settings), base_url="http://127.0.0.1") as client:
        v = client.get("/api/config").json()["vocabulary"]
    assert v == {"states": list(loop.STATES), "run_states": list(loop.RUN_STATES),
                 "motion_states": list(loop.MOTION_STATES), "active_states": list(loop.ACTIVE_STATES),
                 "start_states": list(loop.START_STATES), "stream_start_states": list(vocabulary.STREAM_START_STATES),
                 "tracking_states": list(vocabulary.TRACKING_STATES), "run_statuses": list(vocabulary.RUN_STATUSES),
                 "controllers": list(loop.CONTROLLERS), "pose_fields": list(loop.POSE_NAMES),
                 "pose_units": {"x": "cm", "y": "cm", "z": "cm", "alpha": "deg", "beta": "deg", "gamma": "deg"}}


def _js_lists() -> list[str]:
    """Array literals of two or more quoted names in the dashboard's scripts."""
    found = []
    for path in sorted(JS.glob("*.js")):
        for m in re.finditer(r"\[\s*\"[a-z_]+\"(?:\s*,\s*\"[a-z_]+\"){1,}\s*\]", path.read_text()):
            found.append(f"{path.name}: {m.group()}")
    return found


def test_the_dashboard_spells_out_no_list_of_states_controllers_or_pose_fields():
    core = set(loop.STATES) | set(loop.CONTROLLERS) | set(loop.POSE_NAMES) | set(vocabulary.RUN_STATUSES)
    spelled = [entry for entry in _js_lists()
               if len(set(re.findall(r"\"([a-z_]+)\"", entry.split(": ", 1)[1])) & core) >= 2]
    assert not spelled, "lists the dashboard should take from GET /api/config vocabulary:\n" + "\n".join(spelled)
