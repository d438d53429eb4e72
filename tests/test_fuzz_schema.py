"""Schema-driven fuzzing of a running console (simulator): schemathesis reads /openapi.json and
sends every operation data that fits its schema (positive) and data that does not (negative),
with the token. Every response must be below 500, match its documented status code, content
type and schema, and refuse what the schema refuses; a refused request (4xx) changes nothing
observable. After it, the same server runs Experiment 1 (preset, computed-force gain, ideal
plant, the paper's unbalanced payload) to the ideal result.

The example budget is fixed (hypothesis derandomized) so the test fits the suite; a longer run
with counts is bench/bench_fuzz.py.
"""
from __future__ import annotations

import secrets
import time

import pytest
from support.console import Console
from support.fuzz import EXAMPLES_PER_OPERATION, diff, experiment1_is_ideal, fuzz, observable  # noqa: F401


@pytest.fixture(scope="module")
def fuzz_console(tmp_path_factory):
    base = tmp_path_factory.mktemp("fuzz-console")
    console = Console(base / "data", secrets.token_urlsafe(24), ["--plant", "ideal", "--no-viewer", "--speed", "5"],
                      base / "console.log")
    yield console
    console.stop()


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_schemathesis_finds_nothing_and_the_console_still_works(fuzz_console):
    t0 = time.monotonic()
    result = fuzz(fuzz_console, EXAMPLES_PER_OPERATION)
    elapsed = time.monotonic() - t0
    print(f"fuzz: {result.summary()} in {elapsed:.1f} s")
    assert result.cases >= 100, result.summary()
    assert not result.failures, "\n".join(result.failures[:20])
    assert not [s for s in result.statuses if s >= 500]
    log = fuzz_console.log()
    assert "Traceback (most recent call last)" not in log, log[-3000:]
    metrics = experiment1_is_ideal(fuzz_console)
    assert metrics["spread_max_cm"] < 1e-3, metrics
    assert metrics["tau"] == pytest.approx(0.1629, abs=2e-4)
