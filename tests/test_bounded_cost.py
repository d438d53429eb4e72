"""Bounded cost of the read endpoints: a run's log is streamed from disk whatever its size, and
every list endpoint answers one bounded page (limit/offset, or a cursor for the journal).

Source: the console's requirements ("every endpoint's worst-case time and memory is bounded and
stated"; GET /api/events "bounded page size").
"""
from __future__ import annotations

import os
import tracemalloc
from pathlib import Path

import httpx
import pytest

from control_core.runtime.loop import LOG_COLUMNS
from server.api.routers.paging import DEFAULT_LIMIT, MAX_LIMIT
from server.persistence import LOG_CHUNK_BYTES, Store, complete_rows_size, open_complete_rows, read_complete_rows

HEADER = ",".join(LOG_COLUMNS)
DOC = {"name": "tiny", "samples": [{"t": 0.0, "x": 0, "y": 0, "z": 80, "alpha": 0, "beta": 0, "gamma": 0},
                                   {"t": 1.0, "x": 0, "y": 0, "z": 80, "alpha": 0, "beta": 0, "gamma": 0}]}
CHECK = {"ok": True, "violations": []}


def _row(k: int) -> bytes:
    values = [f"{k * 0.01:.2f}", str(k), "running"] + [f"{(k % 997) * 0.001:.6f}"] * (len(LOG_COLUMNS) - 3)
    return (",".join(values) + "\n").encode()


def _write_log(path: Path, megabytes: float, partial: bytes = b"0.5,runn") -> int:
    """A log of about `megabytes` MB of complete rows, then a half-written one; returns the
    size of its complete part, bytes."""
    block = b"".join(_row(k) for k in range(2000))
    with open(path, "wb") as fh:
        fh.write((HEADER + "\n").encode())
        size = len(HEADER) + 1
        while size < megabytes * 1e6:
            fh.write(block)
            size += len(block)
        fh.write(partial)
    return size


# --- the log, streamed --------------------------------------------------------------------------

def test_a_large_log_is_streamed_in_chunks_with_bounded_memory(tmp_path):
    path = tmp_path / "big.csv"
    complete = _write_log(path, 40)
    tracemalloc.start()
    try:
        chunks, size = open_complete_rows(path, HEADER)
        total, biggest, last = 0, 0, b""
        for chunk in chunks:
            total += len(chunk)
            biggest = max(biggest, len(chunk))
            last = chunk
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert size == complete == total
    assert biggest <= LOG_CHUNK_BYTES and last.endswith(b"\n")
    assert peak < 4 * LOG_CHUNK_BYTES, f"peak {peak} bytes while streaming a {size / 1e6:.0f} MB log"


@pytest.mark.parametrize("content, expected", [
    (b"", b"H\n"),                      # nothing written yet
    (b"H", b"H\n"),                     # a header cut off
    (b"H\n", b"H\n"),
    (b"H\n1,2\n3,", b"H\n1,2\n"),      # the half-written last row is not sent
    (b"H\n1,2\n", b"H\n1,2\n"),
])
def test_only_complete_rows_are_sent(tmp_path, content, expected):
    path = tmp_path / "log.csv"
    path.write_bytes(content)
    chunks, size = open_complete_rows(path, "H")
    assert b"".join(chunks) == expected and size == len(expected)
    assert read_complete_rows(path, "H") == expected
    assert read_complete_rows(tmp_path / "missing.csv", "H") == b"H\n"


def test_the_last_newline_is_found_across_chunks(tmp_path):
    """A partial last row longer than a chunk: the search goes back chunk by chunk."""
    path = tmp_path / "log.csv"
    path.write_bytes(b"H\n1,2\n" + b"9" * (3 * LOG_CHUNK_BYTES + 17))
    with open(path, "rb") as fh:
        assert complete_rows_size(fh) == 6
    path.write_bytes(b"x" * (2 * LOG_CHUNK_BYTES))
    with open(path, "rb") as fh:
        assert complete_rows_size(fh) == 0


def test_rows_appended_while_streaming_are_not_sent(tmp_path):
    path = tmp_path / "log.csv"
    complete = _write_log(path, 1, partial=b"")
    chunks, size = open_complete_rows(path, HEADER)
    first = next(iter(chunks))
    with open(path, "ab") as fh:
        fh.write(_row(1) * 1000)
    rest = b"".join(chunks)
    assert size == complete == len(first) + len(rest)


def _rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


@pytest.mark.slow
def test_the_server_streams_a_large_log_without_holding_it(start_console, tmp_path):
    data = tmp_path / "data"
    store = Store(data)
    try:
        store.add_trajectory("t1", "tiny", DOC, 1.0, 2, CHECK)
        store.add_run("r1", "t1", {"controller": "constant"})
        store.finish_run("r1", "done", {"status": "done"}, None)
        complete = _write_log(store.log_path("r1"), 80)
    finally:
        store.close()
    console = start_console("--plant", "ideal", "--no-viewer", data_dir=data)
    before = _rss_kib(console.proc.pid)
    peak = before
    received = 0
    with httpx.Client(base_url=console.url, timeout=30) as c:
        with c.stream("GET", "/api/runs/r1/log.csv") as r:
            assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
            assert int(r.headers["content-length"]) == complete
            head = b""
            for chunk in r.iter_bytes():
                if len(head) < 4096:
                    head += chunk[:4096]
                received += len(chunk)
                peak = max(peak, _rss_kib(console.proc.pid))
    assert received == complete
    assert head.startswith((HEADER + "\n").encode())
    growth_mb = (peak - before) / 1024
    print(f"\nserver RSS growth while streaming an {complete / 1e6:.0f} MB log: {growth_mb:+.1f} MB")
    # Reading the whole log into memory would add at least its 80 MB.
    assert growth_mb < 30, f"server RSS grew {growth_mb:.1f} MB while sending an 80 MB log"
    os.unlink(data / "logs" / "r1.csv")


# --- lists, paged -------------------------------------------------------------------------------

def test_store_lists_are_paged(tmp_path):
    store = Store(tmp_path)
    try:
        for k in range(7):
            store.add_trajectory(f"t{k}", f"n{k}", DOC, 1.0, 2, CHECK)
            store.add_run(f"r{k}", f"t{k}", {"controller": "constant"})
            store.add_experiment(f"e{k}", 1, "ideal", None)
        assert [t["id"] for t in store.list_trajectories()] == [f"t{k}" for k in range(6, -1, -1)]
        assert [t["id"] for t in store.list_trajectories(3, 2)] == ["t4", "t3", "t2"]
        assert [r["id"] for r in store.list_runs(2, 5)] == ["r1", "r0"]
        assert store.list_runs(5, 7) == []
        assert [e["id"] for e in store.list_experiments(1, 0)] == ["e6"]
        assert store.count("trajectories") == store.count("runs") == store.count("experiments") == 7
        with pytest.raises(ValueError):
            store.count("events; DROP TABLE runs")
    finally:
        store.close()


@pytest.fixture
def crowded_console(start_console, tmp_path):
    """A console whose store holds more trajectories, runs and experiments than one page."""
    data = tmp_path / "data"
    store = Store(data)
    n = MAX_LIMIT + 50
    try:
        for k in range(n):
            store.add_trajectory(f"t{k:05d}", f"n{k}", DOC, 1.0, 2, CHECK)
            store.add_run(f"r{k:05d}", f"t{k:05d}", {"controller": "constant"})
            store.finish_run(f"r{k:05d}", "done", {"status": "done"}, None)
        for k in range(5):
            store.add_experiment(f"e{k}", 1, "ideal", None)
            store.finish_experiment(f"e{k}", "failed", error="test")
    finally:
        store.close()
    return start_console("--plant", "ideal", "--no-viewer", data_dir=data), n


@pytest.mark.slow
def test_list_endpoints_answer_one_bounded_page(crowded_console):
    console, n = crowded_console
    with console.client() as c:
        for path, prefix in (("/api/trajectories", "t"), ("/api/runs", "r")):
            r = c.get(path)
            assert r.status_code == 200
            page = r.json()
            assert len(page) == DEFAULT_LIMIT and int(r.headers["x-total-count"]) == n
            assert page[0]["id"] == f"{prefix}{n - 1:05d}"  # newest first
            r = c.get(path, params={"limit": MAX_LIMIT, "offset": n - 3})
            assert [x["id"] for x in r.json()] == [f"{prefix}{k:05d}" for k in (2, 1, 0)]
            assert len(c.get(path, params={"limit": MAX_LIMIT}).json()) == MAX_LIMIT
            # A whole walk through the pages sees every item once.
            seen, offset = [], 0
            while True:
                got = c.get(path, params={"limit": 400, "offset": offset}).json()
                if not got:
                    break
                seen += [x["id"] for x in got]
                offset += len(got)
            assert len(seen) == len(set(seen)) == n
            for bad in ({"limit": 0}, {"limit": MAX_LIMIT + 1}, {"offset": -1}, {"limit": "ten"}, {"offset": 2**40}):
                r = c.get(path, params=bad)
                assert r.status_code == 422, (path, bad, r.text)
                body = r.json()
                assert body["errors"][0]["field"] in ("limit", "offset"), body
        r = c.get("/api/experiments", params={"limit": 2, "offset": 1})
        assert [e["id"] for e in r.json()] == ["e3", "e2"] and r.headers["x-total-count"] == "5"


@pytest.mark.slow
def test_the_journal_pages_back_with_a_cursor(start_console):
    console = start_console("--plant", "ideal", "--no-viewer")
    with console.client() as c:
        for k in range(12):
            assert c.put("/api/safety/threshold", json={"cond_rate_warn": 400.0 + k}).status_code == 200
        newest = c.get("/api/events", params={"limit": 1000}).json()
        assert len(newest) >= 13
        seen, before = [], None
        while True:
            params = {"limit": 5, **({"before_id": before} if before is not None else {})}
            page = c.get("/api/events", params=params).json()
            assert len(page) <= 5
            if not page:
                break
            seen += [e["id"] for e in page]
            before = page[-1]["id"]
        assert seen == [e["id"] for e in newest]  # newest first, each once, nothing skipped
        assert c.get("/api/events", params={"limit": 1001}).status_code == 422
        assert c.get("/api/events", params={"before_id": -1}).status_code == 422
