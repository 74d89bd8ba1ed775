"""The telemetry process: crash safety, liveliness and the config queryable, the
read-only default, a loop that never blocks, the monitor, the shipped zenoh configs."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from berthil.cli.main import main
from berthil.clock import ManualClock
from berthil.log.record import controller_alive, query_session
from berthil.paths import CONFIG_DIR
from berthil.telemetry import facade
from berthil.telemetry.facade import Telemetry
from berthil.telemetry.keys import KeySpace
from berthil.telemetry.zsession import open_session, tool_config
from tests.telemetry_helpers import JOINTS, endpoint, synthetic_control, telemetry_config

KEYS = KeySpace("bert2")


def tool_session(cfg: object) -> zenoh.Session:
    return open_session(tool_config(cfg.telemetry.zenoh), "test")  # type: ignore[attr-defined]


def test_a_recorder_killed_with_sigkill_loses_at_most_the_last_second(tmp_path: Path) -> None:
    """Real time at 500 Hz; the telemetry process is SIGKILLed 5 s in; ``berthil log
    recover`` gives a valid file holding every cycle up to at most 1 s before the kill.
    Chunks are made too large to fill in 5 s: only the periodic flush bounds the loss.
    The loop goes on; what it handed over is counted as written or dropped."""
    cfg = telemetry_config(tmp_path, "log.chunk_size_bytes=67108864", zenoh=False)
    tel = Telemetry.from_config(cfg, joint_names=JOINTS, log_path=tmp_path / "killed.mcap")
    assert tel._proc is not None
    period = 0.002
    t0 = time.perf_counter()
    k = 0
    try:
        while (now := time.perf_counter()) - t0 < 5.0:
            for j in range(13):
                tel.frame_tap(now, 0x181 + j % 4, bytes([k % 256, j]), True)
            tel.publish_control(**synthetic_control(k, now))
            k += 1
            while time.perf_counter() < t0 + k * period:
                pass
        os.kill(tel._proc.pid, signal.SIGKILL)
        tel._proc.wait(5.0)
        for extra in range(k, k + 50):  # the loop goes on; nothing raises, drops are counted
            tel.publish_control(**synthetic_control(extra, time.perf_counter()))
    finally:
        tel.close()
    stats = tel.stats
    assert stats.dropped_records > 0
    assert stats.records + stats.dropped_records == k + 50
    assert stats.frames + stats.dropped_frames == 13 * k
    killed = tmp_path / "killed.mcap"
    with open(killed, "rb") as f, pytest.raises(Exception):  # noqa: B017  (truncated)
        make_reader(f).get_summary()
    assert main(["log", "recover", str(killed), "-o", str(tmp_path / "ok.mcap")]) == 0
    with open(tmp_path / "ok.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        cycles = [
            json.loads(m.data)["cycle"] for _, _, m in reader.iter_messages(topics=[KEYS.control])
        ]
        attachments = {a.name for a in reader.iter_attachments()}
    assert summary is not None and summary.statistics is not None
    assert cycles == list(range(len(cycles)))
    assert cycles[-1] >= k - 1 - round(1.0 / period), (cycles[-1], k)
    assert {"config.yaml", "bert2.dbc"} <= attachments


def test_liveliness_token_and_config_queryable_while_the_controller_runs(tmp_path: Path) -> None:
    cfg = telemetry_config(tmp_path, "log.enabled=false")
    tel = Telemetry.from_config(cfg, joint_names=JOINTS, seed=3, calibration={"scale": [1, 2]})
    session = tool_session(cfg)
    try:
        assert controller_alive(session, KEYS, 2.0)
        answer = query_session(session, KEYS, 2.0)
        assert answer is not None
        assert answer["calibration"] == {"scale": [1, 2]}
        assert answer["session"]["seed"] == 3 and answer["session"]["joint_names"] == JOINTS
        assert answer["config"]["bus"]["channel"] == cfg.bus.channel
        tel.set_calibration({"scale": [3, 4]})
        deadline = time.monotonic() + 2.0
        while (query_session(session, KEYS, 1.0) or {}).get("calibration") != {"scale": [3, 4]}:
            assert time.monotonic() < deadline
        tel.close()
        assert not controller_alive(session, KEYS, 0.5)
    finally:
        tel.close()
        session.close()


@pytest.mark.parametrize("enabled", [False, True], ids=["disabled", "enabled"])
def test_a_parameter_put_reaches_the_loop_only_when_the_channel_is_enabled(
    tmp_path: Path, enabled: bool
) -> None:
    key = "controller.reference.stiffness_n_per_m"
    cfg = telemetry_config(
        tmp_path,
        "log.enabled=false",
        *(["telemetry.params.enabled=true"] if enabled else []),  # disabled: the default
        f"telemetry.params.allowed=[{key}]",
    )
    tel = Telemetry.from_config(cfg, joint_names=JOINTS)
    session = tool_session(cfg)
    try:
        before = query_session(session, KEYS, 2.0)
        pub = session.declare_publisher(f"{KEYS.params}/{key}")
        deadline = time.monotonic() + (2.0 if enabled else 0.3)
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        assert pub.matching_status.matching is enabled  # disabled: nobody even subscribes
        session.put(f"{KEYS.params}/bus.node_ids", json.dumps([9]))  # never allowed
        pub.put(json.dumps([30.0, 40.0, 30.0]))
        requests = []
        deadline = time.monotonic() + (2.0 if enabled else 0.3)
        while time.monotonic() < deadline and not requests:
            requests += tel.poll_parameters()
            time.sleep(0.01)
        after = query_session(session, KEYS, 2.0)
    finally:
        tel.close()
        session.close()
    if enabled:
        assert [(r.key_path, r.value) for r in requests] == [(key, [30.0, 40.0, 30.0])]
        assert tel.stats.agent is not None and tel.stats.agent["params_refused"] == 1
    else:
        assert requests == []
        assert tel.stats.agent is not None and tel.stats.agent["params_forwarded"] == 0
        assert tel.stats.agent["params_refused"] == 0  # nobody even listened
    assert before == after  # the running config did not change either way


class Blocked(Exception):  # not an OSError: nothing on the way may take it for a broken pipe
    pass


@contextlib.contextmanager
def fails_after(seconds: float) -> Iterator[None]:
    """Raise :class:`Blocked` in the main thread after ``seconds`` (a blocking call is
    interrupted), so a hang fails the test instead of hanging the suite."""

    def expire(signum: int, frame: object) -> None:
        raise Blocked(f"still blocked after {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


def _publish_cycles(tel: Telemetry, clock: ManualClock, n: int) -> None:
    """n cycles of 3 frames and a control sample each, flushed every 10 cycles (batches
    of 10; publish_control alone would send one every 5 ms)."""
    for k in range(n):
        clock.advance(0.002)
        for j in range(3):
            tel.frame_tap(clock.now_s(), 0x181 + j, bytes([k % 256, j]), True)
        tel.publish_control(**synthetic_control(k, clock.now_s()))
        if k % 10 == 9:
            tel.flush()


def test_the_loop_never_blocks_when_the_telemetry_process_stalls(tmp_path: Path) -> None:
    """The telemetry process is stopped (SIGSTOP): the pipe fills, the queue fills, then
    whole batches are dropped and counted; no call blocks (a blocking write would be cut
    by the timer and fail the test)."""
    cfg = telemetry_config(tmp_path, "telemetry.queue_bytes=65536", zenoh=False)
    clock = ManualClock()
    tel = Telemetry.from_config(cfg, clock=clock, joint_names=JOINTS)
    assert tel._proc is not None
    os.kill(tel._proc.pid, signal.SIGSTOP)
    n = 4000
    try:
        with fails_after(20.0):
            _publish_cycles(tel, clock, n)
        assert tel.stats.dropped_records > 0 and tel.stats.dropped_frames > 0
        assert tel.queued_records > 0  # the bounded queue holds what the full pipe did not take
        batch = 10 * (tel._control_size + 13 + 3 * 22) + 13
        assert tel._unsent_bytes <= 65536 + batch  # queue_bytes plus at most one batch
    finally:
        os.kill(tel._proc.pid, signal.SIGCONT)
        tel.close()
    stats = tel.stats
    assert stats.agent is not None
    assert stats.records + stats.dropped_records == n
    assert stats.frames + stats.dropped_frames == 3 * n
    with open(tel.path, "rb") as f:  # type: ignore[arg-type]
        logged = Counter(c.topic for _, c, _ in make_reader(f).iter_messages())
    assert logged[KEYS.control] == stats.records and logged[KEYS.can] == stats.frames


def test_a_lockstep_loop_waits_for_a_stalled_telemetry_process_and_loses_nothing(
    tmp_path: Path,
) -> None:
    """``wait_when_full`` (lock-step: no deadline): the telemetry process is stopped for
    1 s while the loop outruns it; the loop waits instead of dropping, and every record and
    frame is in the log."""
    cfg = telemetry_config(tmp_path, "telemetry.queue_bytes=65536", zenoh=False)
    clock = ManualClock()
    tel = Telemetry.from_config(cfg, clock=clock, joint_names=JOINTS)
    assert tel._proc is not None
    tel.wait_when_full = True
    pid = tel._proc.pid
    os.kill(pid, signal.SIGSTOP)
    resume = threading.Timer(1.0, os.kill, (pid, signal.SIGCONT))
    resume.start()
    n = 4000
    try:
        with fails_after(20.0):
            _publish_cycles(tel, clock, n)
    finally:
        resume.join()
        stats = tel.close()
    assert stats.dropped_records == 0 and stats.dropped_frames == 0
    assert stats.waits > 0 and stats.waited_s > 0.5  # it did wait, for the stalled process
    assert stats.records == n and stats.frames == 3 * n
    with open(tel.path, "rb") as f:  # type: ignore[arg-type]
        logged = Counter(c.topic for _, c, _ in make_reader(f).iter_messages())
    assert logged[KEYS.control] == n and logged[KEYS.can] == 3 * n


def test_a_waiting_loop_gives_up_on_a_stuck_telemetry_process_and_counts_the_drops(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A telemetry process that never reads again: each full flush waits at most
    WAIT_FOR_ROOM_S, then drops and counts the batch as the real-time mode does."""
    monkeypatch.setattr(facade, "WAIT_FOR_ROOM_S", 0.01)
    cfg = telemetry_config(tmp_path, "telemetry.queue_bytes=65536", zenoh=False)
    clock = ManualClock()
    tel = Telemetry.from_config(cfg, clock=clock, joint_names=JOINTS)
    assert tel._proc is not None
    tel.wait_when_full = True
    os.kill(tel._proc.pid, signal.SIGSTOP)
    n = 4000  # beyond what the pipe and the queue hold
    try:
        with fails_after(30.0):
            _publish_cycles(tel, clock, n)
        assert tel.stats.dropped_records > 0 and tel.stats.waits > 0
    finally:
        os.kill(tel._proc.pid, signal.SIGCONT)
        stats = tel.close()
    assert stats.records + stats.dropped_records == n


def test_when_full_auto_waits_in_lockstep_and_drops_in_real_time(tmp_path: Path) -> None:
    from berthil.loop.telemetry import TelemetryObserver
    from berthil.session.deadline import DeadlineMonitor

    def observer_waits(when_full: str, deadline: object) -> bool:
        cfg = telemetry_config(tmp_path, f"telemetry.when_full={when_full}", zenoh=False)
        tel = Telemetry.from_config(cfg, joint_names=JOINTS)
        try:
            session = SimpleNamespace(
                drives=SimpleNamespace(current_limit_ma=np.full(4, 3000.0)), deadline=deadline
            )
            TelemetryObserver.for_session(tel, session)
            return tel.wait_when_full
        finally:
            tel.close()

    monitor = DeadlineMonitor(0.0005, 0.002)
    assert observer_waits("auto", None) is True  # lock-step: no deadline monitor
    assert observer_waits("auto", monitor) is False  # real time
    assert observer_waits("wait", monitor) is True
    assert observer_waits("drop", None) is False


def test_monitor_says_clearly_when_no_controller_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = telemetry_config(tmp_path)
    assert main(["monitor", "--connect", endpoint(cfg)]) == 1
    assert "no controller is running for robot 'bert2'" in capsys.readouterr().err
    assert main(["monitor", "--json", "--connect", endpoint(cfg)]) == 1
    assert json.loads(capsys.readouterr().out)["error"] == "no_controller"


def test_monitor_json_shows_the_running_controller(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import threading

    cfg = telemetry_config(tmp_path, "log.enabled=false")
    tel = Telemetry.from_config(cfg, joint_names=JOINTS)
    stop = threading.Event()

    def loop() -> None:
        k = 0
        while not stop.is_set():
            tel.publish_control(**synthetic_control(k, k * 0.002))
            k += 1
            time.sleep(0.002)

    thread = threading.Thread(target=loop)
    thread.start()
    try:
        args = ["monitor", "--json", "--connect", endpoint(cfg), "--count", "3", "--rate-hz", "5"]
        assert main(args) == 0
    finally:
        stop.set()
        thread.join()
        tel.close()
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert len(lines) == 3
    last = lines[-1]
    assert last["control"]["state"] == "tracking" and last["controls"] > 0
    assert last["tracking_error_m"] == pytest.approx([-0.001] * 3)


@pytest.mark.parametrize("name", ["router", "client", "controller_multihost"])
def test_shipped_zenoh_configs_parse(name: str) -> None:
    cfg = zenoh.Config.from_file(str(CONFIG_DIR / "zenoh" / f"{name}.json5"))
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    if name == "router":
        assert json.loads(cfg.get_json("access_control/default_permission")) == "deny"


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="SCHED_BATCH is Linux's")
def test_the_telemetry_process_yields_to_the_loop_batch_scheduled_at_its_nice_value(
    tmp_path: Path,
) -> None:
    """``telemetry.process_nice`` and SCHED_BATCH for the telemetry process (and the
    threads Zenoh starts in it); the loop's own process keeps its scheduling."""
    cfg = telemetry_config(tmp_path, "telemetry.process_nice=7")
    own = os.sched_getscheduler(0), os.getpriority(os.PRIO_PROCESS, 0)
    with Telemetry.from_config(cfg, joint_names=JOINTS, log_path=tmp_path / "n.mcap") as tel:
        assert tel._proc is not None
        tids = [int(t) for t in os.listdir(f"/proc/{tel._proc.pid}/task")]
        assert len(tids) > 1  # Zenoh's threads too
        for tid in tids:
            assert os.sched_getscheduler(tid) == os.SCHED_BATCH
            assert os.getpriority(os.PRIO_PROCESS, tid) == own[1] + 7
    assert (os.sched_getscheduler(0), os.getpriority(os.PRIO_PROCESS, 0)) == own
