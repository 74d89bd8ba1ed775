"""The real-time session: paced by the clock, the emulator in a thread or outside."""

from __future__ import annotations

import uuid

import numpy as np
import pytest

from berthil.config import BerthilConfig, load_config
from berthil.driver import DriverState
from berthil.emulator.runner import EmulatedArm
from berthil.errors import ConfigError
from berthil.session import DeadlineMonitor, EmulatorDeadError, RealtimeSession

# 100 Hz: a 10 ms period leaves the shared test machine room; the feedback wait (8 ms
# of real time from the SYNC) stays below the period as the config demands, and the
# drives' command watchdog covers 10 periods as the default does at 500 Hz.
RT = (
    "bus.control_rate_hz=100",
    "driver.feedback_timeout_s=0.008",
    "driver.command_watchdog_time_ms=100",
    "bus.tpdo2_every_n_syncs=5",
)


def config(*overrides: str) -> BerthilConfig:
    return load_config(overrides=[f"bus.channel=rt{uuid.uuid4().hex[:12]}", *RT, *overrides])


def test_realtime_with_the_emulator_in_a_thread_paces_cycles_and_serves_sdo_between_them() -> None:
    with RealtimeSession.from_config(config()) as session:
        fb = session.start()
        assert fb.state is DriverState.ENABLED
        currents = np.array([300.0, -200.0, 100.0, 50.0])
        fresh = 0
        t0 = session.clock.now_s()
        for k in range(30):
            fb = session.step(currents)
            fresh += bool(fb.fresh.all())
            if k == 10:
                assert session.sdo_read(2, 0x1018, 1) == 0x42455254  # between two cycles
        elapsed = session.clock.now_s() - t0
        assert elapsed == pytest.approx(30 * session.period_s, abs=0.5 * session.period_s + 0.02)
        assert fresh >= 27 and fb.state is DriverState.ENABLED
        assert session.arm is not None
        np.testing.assert_allclose(session.arm.truth_now().applied_current_ma, currents)
        stats = session.deadline_stats()
        assert stats.cycles == 30 and stats.lateness_p50_s < session.period_s


def test_realtime_with_an_external_emulator_only_opens_the_bus() -> None:
    cfg = config()
    with EmulatedArm(cfg, mode="realtime") as arm:  # "another process": not the session's
        arm.start()
        with RealtimeSession.from_config(cfg, emulator="external") as session:
            assert session.arm is None
            session.start()
            for _ in range(10):
                fb = session.step(np.zeros(4))
            assert fb.state is DriverState.ENABLED
            assert session.sdo_read(4, 0x2202) == 3000


def test_a_dead_emulator_thread_is_a_typed_error_at_the_next_step() -> None:
    with RealtimeSession.from_config(config()) as session:
        session.start()
        session.step(np.zeros(4))
        assert session.arm is not None
        session.arm.stop()  # the thread is gone
        with pytest.raises(EmulatorDeadError, match="thread"):
            session.step(np.zeros(4))


def test_deadline_monitor_counts_late_cycles_and_overruns() -> None:
    monitor = DeadlineMonitor(late_threshold_s=0.5e-3, period_s=2e-3)
    for lateness in [1e-5] * 97 + [0.6e-3, 1e-3, 3e-3]:
        monitor.record(lateness)
    stats = monitor.stats()
    assert (stats.cycles, stats.late_cycles, stats.overruns) == (100, 3, 1)
    assert stats.late_fraction == pytest.approx(0.03)
    assert stats.lateness_p50_s == pytest.approx(1e-5)
    assert stats.lateness_max_s == pytest.approx(3e-3)


def test_config_refuses_a_feedback_timeout_at_or_above_the_control_period() -> None:
    with pytest.raises(ConfigError) as info:
        load_config(overrides=["bus.control_rate_hz=1000", "driver.feedback_timeout_s=0.001"])
    err = info.value
    assert err.key_path == "driver.feedback_timeout_s"
    assert "bus.control_rate_hz" in str(err) and "0.001 s" in str(err)
    # null: a fraction of the period, below it at every rate
    cfg = load_config(overrides=["bus.control_rate_hz=1000", "bus.accept_overload=true"])
    assert cfg.driver.feedback_timeout_for(1e-3) == pytest.approx(0.75e-3)


def test_the_session_shortens_the_gil_switch_interval_while_it_runs_and_restores_it() -> None:
    import sys

    before = sys.getswitchinterval()
    with RealtimeSession.from_config(config("session.gil_switch_interval_s=0.0003")) as session:
        session.start()
        assert sys.getswitchinterval() == pytest.approx(0.0003, abs=2e-6)
    # CPython keeps the interval in whole microseconds (0.0002 s can read back 199 us)
    assert sys.getswitchinterval() == pytest.approx(before, abs=2e-6)
