"""Schemathesis against a real console: every operation of its OpenAPI schema, positive and
negative examples, and what must be unchanged after (shared by the fuzz test and its bench)."""
from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field

import httpx
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (content_type_conformance, negative_data_rejection,
                                               response_schema_conformance, status_code_conformance)

from support.console import Console

CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]
NEGATIVE_CHECKS = CHECKS + [negative_data_rejection]
EXAMPLES_PER_OPERATION = 8


def observable(client: httpx.Client) -> dict:
    """What a refused request must leave as it was."""
    state = client.get("/api/state").json()
    return {"state": state["state"], "halt_reason": state["halt_reason"], "run_id": state["run_id"],
            "payload": client.get("/api/payload").json(),
            "thresholds": client.get("/api/safety/threshold").json(),
            "trajectories": [t["id"] for t in client.get("/api/trajectories").json()],
            "runs": [(r["id"], r["status"]) for r in client.get("/api/runs").json()],
            "experiments": [e["id"] for e in client.get("/api/experiments").json()]}


@dataclass
class FuzzResult:
    cases: int = 0
    statuses: Counter = field(default_factory=Counter)
    per_operation: Counter = field(default_factory=Counter)
    failures: list[str] = field(default_factory=list)
    unsatisfiable: list[str] = field(default_factory=list)

    def summary(self) -> str:
        return (f"{self.cases} cases, statuses {dict(sorted(self.statuses.items()))}, "
                f"{len(self.failures)} failures")


def fuzz(console: Console, examples: int, modes=(GenerationMode.POSITIVE, GenerationMode.NEGATIVE),
         seed_derandomize: bool = True, timeout: float = 60.0) -> FuzzResult:
    """Run schemathesis over every operation of the console's schema; collect, do not raise."""
    schema = schemathesis.openapi.from_url(console.url + "/openapi.json")
    result = FuzzResult()
    headers = dict(console.headers)
    with console.client(timeout=timeout) as client:
        for op_result in schema.get_all_operations():
            operation = op_result.ok()
            for mode in modes:
                if mode == GenerationMode.NEGATIVE and operation.method.upper() == "GET":
                    continue  # path identifiers are any text: nothing a GET could be sent that its schema refuses
                checks = NEGATIVE_CHECKS if mode == GenerationMode.NEGATIVE else CHECKS

                @settings(max_examples=examples, deadline=None, derandomize=seed_derandomize, database=None,
                          phases=[Phase.explicit, Phase.generate], suppress_health_check=list(HealthCheck),
                          report_multiple_bugs=False)
                @given(case=operation.as_strategy(generation_mode=mode))
                def run(case):
                    changing = case.method.upper() != "GET"
                    before = observable(client) if changing else None
                    try:
                        response = case.call(base_url=console.url, headers=headers, timeout=timeout)
                    except Exception as exc:  # a transport error is a failure too (the server must answer)
                        result.failures.append(f"{operation.label} [{mode}]: no answer: {exc!r}")
                        return
                    result.cases += 1
                    result.statuses[response.status_code] += 1
                    result.per_operation[operation.label] += 1
                    try:
                        case.validate_response(response, checks=checks, headers=headers)
                    except Exception as exc:
                        result.failures.append(f"{operation.label} [{mode}] → {response.status_code}: "
                                               f"{str(exc)[:600]}")
                    if changing and 400 <= response.status_code < 500:
                        after = observable(client)
                        if after != before:
                            result.failures.append(f"{operation.label} [{mode}] refused with "
                                                   f"{response.status_code} but changed {diff(before, after)}: "
                                                   f"{ {k: (before[k], after.get(k)) for k in diff(before, after)} }")
                    state = client.get("/api/state").json()["state"]
                    if state in ("parking", "moving", "holding", "streaming", "initial_test", "homing", "running"):
                        # A fuzzed command that was accepted set the platform moving: it would change
                        # the state by itself during the next case. Back to rest first.
                        client.post("/api/halt")
                        state = "halted"
                    if state == "halted":
                        client.post("/api/halt/reset")  # a fuzzed halt is legitimate; keep fuzzing the rest

                try:
                    run()
                except Unsatisfiable:  # nothing to negate (an operation without parameters or body)
                    result.unsatisfiable.append(f"{operation.label} [{mode}]")
    return result


def diff(before: dict, after: dict) -> list[str]:
    return [k for k in before if before[k] != after.get(k)]


def experiment1_is_ideal(console: Console) -> dict:
    """Experiment 1 (preset) with the computed-force gain on the ideal plant, the paper's
    unbalanced payload: every link follows the same first-order system (spread ~1e-4 cm)."""
    with console.client(timeout=60) as c:
        deadline = time.monotonic() + 60
        while (state := c.get("/api/state").json()["state"]) not in ("idle", "done", "parked"):
            if state == "halted":
                assert c.post("/api/halt/reset").status_code == 200
            elif state == "streaming":  # the fuzzer may have left a mode running: back to rest
                c.post("/api/stream/stop")
            elif state == "holding":
                c.post("/api/park")
            assert time.monotonic() < deadline, f"the console is still {state}: a run cannot start"
            time.sleep(0.1)
        assert c.put("/api/safety/threshold", json={"cond_halt": 1000.0, "cond_rate_warn": 500.0}).status_code == 200
        from control_core.config import load_config
        from control_core.model.kinematics import Geometry
        p1 = Geometry.from_config(load_config()).P[0].tolist()
        r = c.put("/api/payload", json={"masses": [{"weight_kgf": 150.0, "position_cm": p1}]})
        assert r.status_code == 200, r.text[:500]
        up = c.post("/api/trajectories", json={"preset": "experiment1"})
        assert up.status_code == 201 and up.json()["check"]["ok"], up.text[:500]
        run = c.post("/api/runs", json={"trajectory_id": up.json()["id"], "controller": "computed_force"})
        assert run.status_code == 201, run.text[:500]
        record = console.wait_run(run.json()["id"], ("done", "halted"), timeout=120)
    assert record["status"] == "done", record
    return record["metrics"]
