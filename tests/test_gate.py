"""hil.gate.Gate: a waiter wakes once, when its predicate holds, never on a mere change."""

from __future__ import annotations

import threading
import time

from hil.gate import Gate


class _Counted:
    """A predicate that counts its calls and the threads it ran in."""

    def __init__(self, state: dict[str, int], need: int) -> None:
        self.state, self.need = state, need
        self.threads: set[str] = set()

    def __call__(self) -> bool:
        self.threads.add(threading.current_thread().name)
        return self.state["n"] >= self.need


def test_the_waiter_wakes_when_its_predicate_holds_and_the_changer_tests_it():
    gate, state = Gate(), {"n": 0}
    pred = _Counted(state, 5)
    woke: list[float] = []

    def waiter() -> None:
        with gate:
            assert gate.wait_for(pred, timeout=5.0)
            woke.append(time.monotonic())

    t = threading.Thread(target=waiter, name="waiter")
    t.start()
    while True:  # until the waiter is parked
        with gate:
            if gate._waiters:
                break
        time.sleep(0.001)
    for _ in range(5):
        with gate:
            state["n"] += 1
        if state["n"] < 5:
            time.sleep(0.01)
            assert not woke  # four changes that do not satisfy it: no wake
    t.join(5.0)
    assert woke and not t.is_alive()
    assert "MainThread" in pred.threads  # tested by the thread that changed the state
    with gate:
        assert gate._waiters == []


def test_a_timeout_returns_false_and_leaves_no_waiter():
    gate = Gate()
    with gate:
        t0 = time.monotonic()
        assert gate.wait_for(lambda: False, timeout=0.05) is False
        assert time.monotonic() - t0 >= 0.04
        assert gate._waiters == []


def test_a_predicate_true_at_once_does_not_wait():
    gate = Gate()
    with gate:
        assert gate.wait_for(lambda: True, timeout=None)


def test_a_change_made_by_a_waiting_caller_releases_the_others():
    """A caller that changes the state and then waits itself still wakes the waiters its own
    change satisfied (before it parks)."""
    gate, state = Gate(), {"n": 0}
    done = threading.Event()

    def first() -> None:
        with gate:
            gate.wait_for(lambda: state["n"] >= 1, timeout=5.0)
        done.set()

    t = threading.Thread(target=first)
    t.start()
    while True:
        with gate:
            if gate._waiters:
                break
        time.sleep(0.001)
    with gate:
        state["n"] = 1  # satisfies the first waiter, then this thread waits for what never comes
        assert gate.wait_for(lambda: state["n"] >= 2, timeout=0.2) is False
    assert done.wait(5.0)
    t.join(5.0)


def test_many_waiters_and_changers_lose_no_wake():
    gate, state = Gate(), {"n": 0}
    rounds = 200
    finished: list[int] = []

    def waiter(i: int) -> None:
        for k in range(1, rounds + 1):
            with gate:
                assert gate.wait_for(lambda k=k: state["n"] >= k, timeout=10.0)
        finished.append(i)

    waiters = [threading.Thread(target=waiter, args=(i,)) for i in range(4)]
    for t in waiters:
        t.start()
    for _ in range(rounds):
        with gate:
            state["n"] += 1
    for t in waiters:
        t.join(20.0)
    assert sorted(finished) == [0, 1, 2, 3]
