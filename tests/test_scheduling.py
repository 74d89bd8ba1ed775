"""Real-time scheduling of the control and emulator threads (berthil.scheduling)."""

from __future__ import annotations

import logging
import os
import threading
import uuid
from typing import Any

import numpy as np
import pytest

from berthil import scheduling
from berthil.config import load_config
from berthil.errors import ConfigError
from berthil.scheduling import ThreadScheduling, restore, set_realtime, thread_scheduling
from berthil.session import RealtimeSession

pytestmark = pytest.mark.skipif(not scheduling.supported(), reason="needs sched_setscheduler")

RT = (
    "bus.control_rate_hz=100",
    "driver.feedback_timeout_s=0.008",
    "driver.command_watchdog_time_ms=100",
    "bus.tpdo2_every_n_syncs=5",
)


def _fifo_allowed() -> bool:
    before = thread_scheduling()
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except PermissionError:
        return False
    restore(before)
    return True


@pytest.fixture(autouse=True)
def _fresh_warnings() -> None:
    scheduling._warned.clear()


class FakeScheduler:
    """Stands in for the kernel: records what was asked, in which thread."""

    def __init__(self, refuse: type[OSError] | None = None) -> None:
        self.refuse = refuse
        self.calls: list[tuple[str, int, int]] = []
        self.policy = {threading.get_ident(): (os.SCHED_OTHER, 0)}

    def setscheduler(self, pid: int, policy: int, param: Any) -> None:
        assert pid == 0
        if self.refuse is not None:
            raise self.refuse(1, "Operation not permitted")
        self.calls.append((threading.current_thread().name, policy, param.sched_priority))
        self.policy[threading.get_ident()] = (policy, param.sched_priority)

    def getscheduler(self, pid: int) -> int:
        return self.policy.get(threading.get_ident(), (os.SCHED_OTHER, 0))[0]

    def getparam(self, pid: int) -> Any:
        return os.sched_param(self.policy.get(threading.get_ident(), (os.SCHED_OTHER, 0))[1])


@pytest.fixture
def fake(monkeypatch: pytest.MonkeyPatch) -> FakeScheduler:
    f = FakeScheduler()
    monkeypatch.setattr(os, "sched_setscheduler", f.setscheduler)
    monkeypatch.setattr(os, "sched_getscheduler", f.getscheduler)
    monkeypatch.setattr(os, "sched_getparam", f.getparam)
    return f


def test_set_realtime_asks_for_fifo_reset_on_fork_and_restore_puts_the_thread_back(
    fake: FakeScheduler,
) -> None:
    before = set_realtime(50, what="control thread")
    assert before == ThreadScheduling(os.SCHED_OTHER, 0)
    name = threading.current_thread().name
    assert fake.calls == [(name, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, 50)]
    restore(before)
    assert fake.calls[-1] == (name, os.SCHED_OTHER, 0)


def test_none_changes_nothing_and_a_priority_outside_1_to_99_is_refused(
    fake: FakeScheduler,
) -> None:
    assert set_realtime(None, what="control thread") is None
    for bad in (0, 100, -5):
        with pytest.raises(ValueError, match=r"1\.\.99"):
            set_realtime(bad, what="control thread")
    assert fake.calls == []


def test_without_permission_one_warning_says_how_to_allow_it_and_the_thread_goes_on(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    f = FakeScheduler(refuse=PermissionError)
    monkeypatch.setattr(os, "sched_setscheduler", f.setscheduler)
    with caplog.at_level(logging.WARNING, logger="berthil.scheduling"):
        assert set_realtime(50, what="control thread") is None
        assert set_realtime(50, what="emulator thread") is None  # the same reason: once
    warnings = [r.getMessage() for r in caplog.records]
    assert len(warnings) == 1
    assert "control thread" in warnings[0] and "rtprio" in warnings[0]
    assert "realtime_priority: null" in warnings[0]


@pytest.mark.parametrize("value", ["0", "100", "fifo"])
def test_the_config_refuses_a_priority_outside_1_to_99(value: str) -> None:
    with pytest.raises(ConfigError, match=r"session\.realtime_priority"):
        load_config(overrides=[f"session.realtime_priority={value}"])


def _session_config(*overrides: str) -> Any:
    return load_config(overrides=[f"bus.channel=sc{uuid.uuid4().hex[:10]}", *RT, *overrides])


def test_a_realtime_session_puts_its_control_and_emulator_threads_under_fifo_then_restores(
    fake: FakeScheduler,
) -> None:
    with RealtimeSession.from_config(_session_config("session.realtime_priority=42")) as session:
        session.start()
        for _ in range(3):
            session.step(np.zeros(4))
        asked = {name: prio for name, policy, prio in fake.calls}
        assert asked[threading.current_thread().name] == 42
        emulator = [prio for name, prio in asked.items() if name.startswith("berthil-emulator")]
        assert emulator == [43]  # one above: the drives answer first
    assert fake.calls[-1] == (threading.current_thread().name, os.SCHED_OTHER, 0)


def test_realtime_priority_null_leaves_every_thread_alone(fake: FakeScheduler) -> None:
    with RealtimeSession.from_config(_session_config("session.realtime_priority=null")) as session:
        session.start()
        session.step(np.zeros(4))
    assert fake.calls == []


@pytest.mark.skipif(not _fifo_allowed(), reason="this process may not use SCHED_FIFO")
def test_on_this_machine_the_threads_really_run_under_fifo() -> None:
    before = thread_scheduling()
    with RealtimeSession.from_config(_session_config()) as session:
        session.start()
        session.step(np.zeros(4))
        mine = thread_scheduling()
        assert mine is not None and mine.realtime and mine.priority == 50
        assert session.arm is not None and session.arm._thread is not None
        native = session.arm._thread.native_id
        assert native is not None
        emulator = thread_scheduling(native)
        assert emulator is not None and emulator.realtime and emulator.priority == 51
    assert thread_scheduling() == before


def test_a_realtime_session_freezes_the_heap_for_its_run_and_thaws_it_at_close() -> None:
    import gc

    before = gc.get_freeze_count()
    with RealtimeSession.from_config(_session_config("session.realtime_priority=null")) as session:
        session.start()
        session.step(np.zeros(4))
        assert gc.get_freeze_count() > before  # a full collection now skips all of it
    assert gc.get_freeze_count() == 0
