"""The stream's alarms of the server's alarm board (server/operation/alarms.py), from the frames'
``motion.stream`` as the server sees them: held, lost (the park on its own) and dropped targets,
each one alarm per cause, cleared when its condition goes away; frames a client could not trust
(no motion, a stream that is not an object, counts that are not numbers) raise nothing."""
from __future__ import annotations

import pytest

from server.operation.alarms import AlarmBoard


class Journal:
    def __init__(self):
        self.events = []

    def record(self, kind, source, message, details=None):
        self.events.append((kind, source, message, details))


def frame(state: str, held: bool = False, dropped: int = 0, source: str | None = "udp:127.0.0.1:5000") -> dict:
    stream = {"source": source, "named": False, "received": 10, "limited": 0, "dropped": dropped,
              "rate_hz": 60.0, "held": held}
    return {"state": state, "halt_reason": None,
            "motion": {"kind": "stream", "stream": stream} if state == "streaming" else {"kind": "park", "stream": None}}


@pytest.fixture
def board():
    return AlarmBoard(Journal(), stream_timeout_ms=200.0, stream_park_s=5.0)


def standing(board: AlarmBoard) -> dict[str, dict]:
    return {a["cause"]: a for a in board.list() if a["cleared"] is None}


def test_held_then_lost_then_parked(board):
    board.observe(frame("holding"), {})
    board.observe(frame("streaming"), {})
    assert standing(board) == {}
    board.observe(frame("streaming", held=True), {})
    held = standing(board)["stream:held"]
    assert held["priority"] == "medium" and "200 ms" in held["text"] and "5 s" in held["text"]
    assert "udp:127.0.0.1:5000" in held["text"]
    board.observe(frame("streaming", held=True), {})
    assert board.get(held["id"])["count"] == 1, "one alarm per hold, not one per frame"
    board.observe(frame("parking"), {})
    now = standing(board)
    assert set(now) == {"stream:lost"} and now["stream:lost"]["priority"] == "high"
    assert "5 s" in now["stream:lost"]["text"] and "parks" in now["stream:lost"]["text"]
    board.observe(frame("parking"), {})
    assert "stream:lost" in standing(board)
    board.observe(frame("parked"), {})
    assert standing(board) == {}
    assert board.get(now["stream:lost"]["id"])["acknowledged"] is None, "cleared, still to acknowledge"
    assert board.active_ids() == [now["stream:lost"]["id"], held["id"]]


def test_targets_followed_again_clear_the_hold(board):
    board.observe(frame("streaming"), {})
    board.observe(frame("streaming", held=True), {})
    board.observe(frame("streaming", held=False), {})
    assert standing(board) == {}
    board.observe(frame("streaming", held=True), {})
    assert standing(board)["stream:held"]["count"] == 2, "the hold came back before it was acknowledged"


def test_dropped_targets_raise_until_another_source_is_followed(board):
    board.observe(frame("streaming"), {})
    board.observe(frame("streaming", dropped=3), {})
    a = standing(board)["stream:dropped"]
    assert "3 target(s) dropped" in a["text"] and "udp:127.0.0.1:5000" in a["text"] and a["dropped"] == 3
    board.observe(frame("streaming", dropped=3), {})
    assert board.get(a["id"])["count"] == 1, "no new drop, no new raise"
    board.observe(frame("streaming", dropped=9), {})
    assert board.get(a["id"])["count"] == 1, "drops that keep coming are one alarm, raised once"
    board.observe(frame("streaming", dropped=9, source="udp:127.0.0.1:6000"), {})
    assert standing(board) == {}, "accepting the restarted sender clears it"
    board.observe(frame("streaming", dropped=12, source="udp:127.0.0.1:6000"), {})
    again = standing(board)["stream:dropped"]
    assert again["id"] == a["id"] and again["count"] == 2 and "12 target(s)" in again["text"], "back before acknowledged"
    board.observe(frame("holding"), {})
    assert standing(board) == {}


def test_a_stream_stopped_by_the_operator_is_not_lost(board):
    board.observe(frame("streaming", held=True, dropped=2), {})
    board.observe(frame("holding"), {})
    assert standing(board) == {}
    assert not any(a["cause"] == "stream:lost" for a in board.list())


@pytest.mark.parametrize("motion", [None, "stream", 7, {"kind": "stream"}, {"kind": "stream", "stream": "x"},
                                    {"kind": "stream", "stream": None}])
def test_frames_without_a_readable_stream_raise_nothing(board, motion):
    board.observe({"state": "streaming", "motion": motion}, {})
    board.observe({"state": "parking", "motion": None}, {})
    assert board.list() == []


def test_counts_that_are_not_numbers_raise_nothing(board):
    board.observe(frame("streaming"), {})
    bad = frame("streaming")
    bad["motion"]["stream"]["dropped"] = "many"
    board.observe(bad, {})
    board.observe(frame("streaming"), {})
    bad["motion"]["stream"]["dropped"] = True
    board.observe(bad, {})
    assert board.list() == []
