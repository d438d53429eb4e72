"""The console's state machine: one enum of states, every transition in one table."""
from __future__ import annotations

import pytest
from hypothesis import given, settings, strategies as st

from control_core.runtime import loop
from control_core.runtime.states import (ACTIVE_STATES, MOTION_STATES, RUN_STATES, START_STATES, STATES, TRANSITIONS, Event,
                                 State, StateError, StateMachine)
from server.api.models.common import ConsoleState


def test_the_api_states_are_the_enum_values_and_the_loop_re_exports_them():
    """property: one list of states; the API's literal and control_core.runtime.loop's names derive from it."""
    assert STATES == tuple(s.value for s in State)
    assert set(ConsoleState.__args__) == set(STATES)
    assert loop.STATES is STATES and loop.START_STATES is START_STATES and loop.StateError is StateError
    assert ACTIVE_STATES == RUN_STATES + MOTION_STATES
    assert set(START_STATES) <= set(STATES) and "halted" not in START_STATES


@pytest.mark.parametrize("path,end", [
    ((Event.START_RUN, Event.BIAS_DONE, Event.HOMED, Event.TRAJECTORY_END), "done"),
    ((Event.PARK, Event.PARK_SETTLED), "parked"),
    ((Event.MOVE, Event.MOVE_SETTLED, Event.STREAM_START, Event.STREAM_STOP), "holding"),
    ((Event.MOVE, Event.MOVE_SETTLED, Event.STREAM_START, Event.STREAM_LOST, Event.PARK_SETTLED), "parked"),
    ((Event.HALT, Event.RESET), "idle"),
])
def test_the_paths_of_the_console(path, end):
    sm = StateMachine()
    for event in path:
        sm.fire(event)
    assert sm.state == end and isinstance(sm.state, str) and type(sm.state) is str


@pytest.mark.parametrize("state,event", [("idle", Event.BIAS_DONE), ("running", Event.START_RUN),
                                         ("idle", Event.RESET), ("halted", Event.HALT), ("moving", Event.STREAM_START),
                                         ("halted", Event.PARK)])
def test_a_move_the_table_has_not_is_refused_naming_state_and_event(state, event):
    sm = StateMachine(state)
    with pytest.raises(StateError) as info:
        sm.fire(event)
    assert state in str(info.value) and event.value in str(info.value)
    assert sm.state == state   # nothing changed


def test_halt_from_every_state_and_only_reset_leaves_halted():
    for s in STATES:
        sm = StateMachine(s)
        assert sm.halt() is (s != "halted") and sm.state == "halted"
    assert [e for (s, e) in TRANSITIONS if s is State.HALTED] == [Event.RESET]


def test_an_unknown_state_is_refused():
    with pytest.raises(ValueError, match="unknown state 'flying'"):
        StateMachine("flying")


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from(list(Event)), max_size=40))
def test_any_sequence_of_events_follows_the_table_exactly(events):
    """property: fire() moves exactly as TRANSITIONS says and refuses everything else unchanged."""
    sm = StateMachine()
    for event in events:
        before = State(sm.state)
        expected = TRANSITIONS.get((before, event))
        if expected is None:
            with pytest.raises(StateError):
                sm.fire(event)
            assert sm.state == before.value
        else:
            assert sm.fire(event) == expected.value == sm.state
