"""Control authority's arm and hand-over (server/operation/control.py) and what is kept across a restart
(server/persistence/kept_state.py, AlarmBoard.standing/restore) in-process, on a clock of the test's own:
an arm is one command's, expires, is given back when the command is refused, is dropped by a
halt; the kept file is replaced atomically with mode 0600, and a damaged one is ignored."""
from __future__ import annotations

import json
import os
import stat

import pytest

from server.operation.alarms import AlarmBoard
from server.operation.control import NOT_ARMED, ControlAuthority, ControlRefused
from server.persistence.kept_state import FILE_NAME, Keeper, KeptState
from server.persistence.users import User

ALICE, BOB, EVE = User("alice", "operator"), User("bob", "operator"), User("eve", "engineer")


class Journal:
    def __init__(self):
        self.events: list[tuple[str, str, str, dict]] = []

    def record(self, kind, source, message, data=None, **_):
        self.events.append((kind, source, message, data or {}))


class Clock:
    def __init__(self, t: float = 1_766_370_000.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def world():
    clock, journal, state = Clock(), Journal(), {"now": "idle"}
    control = ControlAuthority(journal, lambda: state["now"], 600.0, clock, arm_required=True, arm_timeout_s=30.0)
    return control, clock, journal, state


def test_a_motion_command_without_an_arm_is_refused(world):
    control, *_ = world
    with pytest.raises(ControlRefused) as refused:
        with control.motion(ALICE, "park"):
            pytest.fail("the command ran without an arm")
    assert refused.value.message == NOT_ARMED and refused.value.field == "armed" and refused.value.value is False
    assert control.holder == "alice"   # the first command still took control


def test_an_arm_is_one_commands_and_the_journal_says_who(world):
    control, clock, journal, _ = world
    control.take(ALICE)
    status = control.arm(ALICE)
    assert status["armed"] and status["armed_until"] == clock.t + 30.0 and status["armed_left_s"] == 30.0
    ran = []
    with control.motion(ALICE, "park"):
        ran.append("park")
    assert ran == ["park"] and control.status()["armed"] is False
    with pytest.raises(ControlRefused):
        with control.motion(ALICE, "engage"):
            ran.append("engage")
    assert ran == ["park"]
    kinds = [e[3].get("control") for e in journal.events]
    assert "arm" in kinds and "arm used" in kinds
    assert any("armed by alice" in e[2] for e in journal.events)


def test_a_refused_command_gives_the_arm_back(world):
    control, *_ = world
    control.take(ALICE)
    control.arm(ALICE)
    with pytest.raises(ValueError):
        with control.motion(ALICE, "move"):
            raise ValueError("the path fails the check")
    assert control.status()["armed"] is True


def test_an_arm_expires_and_a_halt_drops_it(world):
    control, clock, _, state = world
    control.take(ALICE)
    control.arm(ALICE)
    clock.t += 30.0
    assert control.status()["armed"] is False
    with pytest.raises(ControlRefused):
        with control.motion(ALICE, "park"):
            pass
    control.arm(ALICE)
    state["now"] = "halted"
    assert control.status()["armed"] is False
    with pytest.raises(ControlRefused, match="reset the halt first"):
        control.arm(ALICE)


def test_only_the_holder_arms_and_a_hand_over_disarms(world):
    control, _, journal, _ = world
    control.take(ALICE)
    with pytest.raises(ControlRefused, match="bob is not in control \\(alice is\\)"):
        control.arm(BOB)
    control.arm(ALICE)
    with pytest.raises(ControlRefused, match="only the holder or an engineer"):
        control.hand_over(BOB, BOB)
    status = control.hand_over(ALICE, BOB)
    assert status["holder"] == "bob" and status["armed"] is False
    e = journal.events[-1][3]
    assert e == {"control": "hand over", "user": "alice", "from": "alice", "to": "bob", "role": "operator"}
    assert control.hand_over(EVE, ALICE)["holder"] == "alice"   # an engineer, whoever holds it


def test_on_the_simulator_no_arm_is_needed():
    control = ControlAuthority(Journal(), lambda: "idle", 600.0, Clock())
    with control.motion(ALICE, "park"):
        pass
    assert control.status()["arm_required"] is False


def test_the_holder_and_standing_alarms_come_back(tmp_path):
    clock, journal = Clock(), Journal()
    alarms = AlarmBoard(journal, clock=clock)
    control = ControlAuthority(journal, lambda: "idle", 600.0, clock)
    raised = alarms.raise_alarm("halt:operator halt", "medium", "halted: operator halt", reason="operator halt")
    done = alarms.raise_alarm("halt:other", "high", "halted: other")
    alarms.clear("halt:other", "reset")
    alarms.acknowledge(done["id"], "alice")   # cleared and acknowledged: not kept
    control.take(ALICE)
    keeper = Keeper(KeptState(tmp_path), alarms, control)
    assert keeper.due()
    keeper.save()
    assert not keeper.due()
    path = tmp_path / FILE_NAME
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert [p.name for p in tmp_path.iterdir()] == [FILE_NAME]   # no temporary file left

    clock.t += 100.0
    alarms2, control2 = AlarmBoard(journal, clock=clock), ControlAuthority(journal, lambda: "idle", 600.0, clock)
    Keeper(KeptState(tmp_path), alarms2, control2).restore(lambda name: name == "alice")
    assert control2.holder == "alice" and control2.status()["since"] == clock.t - 100.0
    assert [a["id"] for a in alarms2.list()] == [raised["id"]]
    assert alarms2.list()[0] == raised
    assert alarms2.raise_alarm("new", "low", "new")["id"] == "A3"   # ids go on after the kept ones
    # The restored halt alarm is cleared once the new loop is seen not halted.
    alarms2.observe({"state": "idle"}, {})
    assert alarms2.get(raised["id"])["cleared"] is not None
    # The idle release counts on from the last command before the restart.
    clock.t += 600.0
    control2.expire()
    assert control2.holder is None


def test_a_holder_who_may_no_longer_hold_control_is_not_restored(tmp_path):
    clock, journal = Clock(), Journal()
    control = ControlAuthority(journal, lambda: "idle", 600.0, clock)
    control.take(ALICE)
    Keeper(KeptState(tmp_path), AlarmBoard(journal, clock=clock), control).save()
    again = ControlAuthority(journal, lambda: "idle", 600.0, clock)
    Keeper(KeptState(tmp_path), AlarmBoard(journal, clock=clock), again).restore(lambda name: False)
    assert again.holder is None


@pytest.mark.parametrize("content", [b"{not json", b"\xff\xfe", b"[]", b'{"format": 99}', b"",
                                     json.dumps({"format": 1, "alarms": [{"id": "../x"}, 3, {"id": "A1"}],
                                                 "control": {"holder": 5}}).encode()])
def test_a_damaged_file_is_ignored(tmp_path, content, caplog):
    (tmp_path / FILE_NAME).write_bytes(content)
    journal, clock = Journal(), Clock()
    alarms, control = AlarmBoard(journal, clock=clock), ControlAuthority(journal, lambda: "idle", 600.0, clock)
    Keeper(KeptState(tmp_path), alarms, control).restore(lambda name: True)
    assert alarms.list() == [] and control.holder is None


def test_an_unwritable_directory_is_logged_not_raised(tmp_path, caplog):
    target = tmp_path / "file-not-dir"
    target.write_text("x")
    assert KeptState(target).save([], {}) is False
    assert "cannot be written" in caplog.text


def test_while_halted_the_refusal_names_the_halt_not_the_arm(world):
    control, _, _, state = world
    control.halt_reason = lambda: "previous run interrupted: run 1 was active"
    control.take(ALICE)
    state["now"] = "halted"
    with pytest.raises(ControlRefused) as refused:
        with control.motion(ALICE, "start run"):
            pass
    assert refused.value.field == "state" and "previous run interrupted" in refused.value.message
    assert "reset the halt" in refused.value.message
