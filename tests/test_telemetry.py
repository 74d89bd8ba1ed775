"""Telemetry over Zenoh and MCAP session logs: the acceptance tests of issue 11.

Each test uses its own free TCP port on 127.0.0.1 and its own virtual CAN channel.
Logs are read back with the ``mcap`` library only (not berthil's reader) where the
test is about the file.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections import Counter
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from berthil.clock import ManualClock
from berthil.telemetry.facade import Telemetry, claim_session_path
from berthil.telemetry.keys import KeySpace
from berthil.telemetry.schemas import SCHEMA_NAMES, ControlSample, encode, json_schema
from berthil.telemetry.wire import CONTROL_FIELDS
from berthil.telemetry.zsession import TelemetryError
from tests.telemetry_helpers import (
    JOINTS,
    berthil_run,
    endpoint,
    read_log,
    synthetic_control,
    telemetry_config,
)
from tests.telemetry_helpers import truth_results as truth_results  # the fixture

KEYS = KeySpace("bert2")


def control_cycles(log: dict[str, list[tuple[int, bytes]]]) -> list[int]:
    return [json.loads(p)["cycle"] for _, p in log.get(KEYS.control, [])]


# --------------------------------------------------------------------------- schemas


def control_message(fields: dict[str, Any]) -> ControlSample:
    return ControlSample(
        **{k: v.tolist() if hasattr(v, "tolist") else v for k, v in fields.items()}
    )


def test_every_schema_is_named_inlined_and_accepts_its_own_messages() -> None:
    sample = control_message(synthetic_control(3, 0.006))
    schema = json_schema(type(sample))
    assert schema["title"] == "berthil.ControlSample"
    assert "$defs" not in json.dumps(schema) and "$ref" not in json.dumps(schema)

    jsonschema.validate(json.loads(encode(sample)), schema)
    bad = json.loads(encode(sample))
    bad["x_m"] = "not a vector"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, schema)
    assert set(SCHEMA_NAMES.values()) >= {"foxglove.JointStates", "berthil.CanFrame"}


def test_a_control_sample_goes_over_in_binary_and_is_logged_as_its_json(tmp_path: Path) -> None:
    """The loop packs the values (numpy arrays or lists); the telemetry process builds the
    JSON: the same bytes as encoding the ControlSample directly. A vector of the wrong
    length is an error naming it; a frame longer than classic CAN's 8 bytes is counted."""
    assert ControlSample.__struct_fields__ == CONTROL_FIELDS
    cfg = telemetry_config(tmp_path, zenoh=False)
    tel = Telemetry.from_config(cfg, clock=ManualClock(), joint_names=JOINTS)
    fields = synthetic_control(7, 0.014)
    try:
        tel.frame_tap(0.014, 0x181, b"\x01\x02", True)
        tel.frame_tap(0.014, 0x181, bytes(12), True)  # not classic CAN: counted, not logged
        tel.publish_control(**fields)
        tel.publish_control(**{**fields, "cycle": 8, "state": "stopping", "c": 0.25})
        with pytest.raises(TelemetryError, match=r"x_r_m.*2 values, expected 3"):
            tel.publish_control(**{**fields, "x_r_m": [0.1, 0.2]})
    finally:
        tel.close()
    log = read_log(tel.path)  # type: ignore[arg-type]
    assert [json.loads(p)["data"] for _, p in log[KEYS.can]] == [[1, 2]]
    assert tel.stats.agent is not None and tel.stats.agent["frames_too_long"] == 1
    logged = [p for _, p in log[KEYS.control]]
    expected = control_message(fields)
    assert logged[0] == encode(expected)
    assert json.loads(logged[1]) == {
        **json.loads(encode(expected)),
        "cycle": 8,
        "state": "stopping",
        "c": 0.25,
    }


def test_captured_control_samples_are_packed_in_order_and_a_bad_one_is_an_error(
    tmp_path: Path,
) -> None:
    """``publish_control_later``: the captures become the same records as
    ``publish_control`` would make, in their places among the other records; a capture
    that does not fit is a TelemetryError at its packing and its batch is counted as
    dropped, not sent."""
    cfg = telemetry_config(tmp_path, zenoh=False)
    tel = Telemetry.from_config(cfg, clock=ManualClock(), joint_names=JOINTS)
    fields = [synthetic_control(k, 0.002 * k) for k in range(12)]
    try:

        def later_then_flush(capture: int) -> None:  # packed at the latest at the flush
            tel.publish_control_later(capture)
            tel.flush()

        with pytest.raises(TelemetryError, match="set_control_source"):
            later_then_flush(0)
        assert tel.stats.dropped_records == 1
        tel.set_control_source(lambda k: tuple(fields[k].values()))
        for k in range(6):
            tel.publish_control_later(k)
        tel.event("phase", "between")
        tel.publish_control(**fields[6])
        for k in range(7, 12):
            tel.publish_control_later(k)
        tel.flush()
        bad = {**fields[0], "x_m": [0.0, 0.0]}
        tel.set_control_source(lambda k: tuple(bad.values()))
        with pytest.raises(TelemetryError, match=r"x_m.*2 values, expected 3"):
            later_then_flush(0)
    finally:
        tel.close()
    assert tel.stats.dropped_records == 2 and tel.stats.records == 13
    log = read_log(tel.path)  # type: ignore[arg-type]
    assert [p for _, p in log[KEYS.control]] == [encode(control_message(f)) for f in fields]
    assert [json.loads(p)["name"] for _, p in log[KEYS.events]] == ["between"]
    with open(tel.path, "rb") as f:  # type: ignore[arg-type]
        order = [
            json.loads(m.data).get("cycle", "event") if c.topic != KEYS.events else "event"
            for _, c, m in make_reader(f).iter_messages(log_time_order=False)
            if c.topic in (KEYS.control, KEYS.events)
        ]
    assert order == [0, 1, 2, 3, 4, 5, "event", 6, 7, 8, 9, 10, 11]


# --------------------------------------------------------------------------- zenoh


def test_a_subscriber_in_another_process_receives_every_control_sample(tmp_path: Path) -> None:
    """10 s of lock-step cycles at 500 Hz (5000 samples, with 13 frames each), handed over
    at 10x real time, reach ``berthil record`` in another process: counts and cycle
    numbers match, none lost."""
    cfg = telemetry_config(tmp_path)
    clock = ManualClock()
    tel = Telemetry.from_config(cfg, clock=clock, joint_names=JOINTS)
    rec_path = tmp_path / "recorded.mcap"
    rec = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "berthil",
            "record",
            "--connect",
            endpoint(cfg),
            "-o",
            str(rec_path),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert rec.stdout is not None
        assert rec.stdout.readline().startswith("recording")
        assert tel.wait_for_subscriber(10.0)
        t0 = time.perf_counter()
        for k in range(5000):
            clock.advance(0.002)
            for j in range(13):
                tel.frame_tap(clock.now_s(), 0x181 + j % 4, bytes([k % 256, j]), j % 2 == 0)
            tel.publish_control(**synthetic_control(k, clock.now_s()))
            while time.perf_counter() < t0 + (k + 1) * 0.0002:  # 10x real time
                pass
        stats = tel.close()
        out, _ = rec.communicate(timeout=30)
    finally:
        tel.close()
        if rec.poll() is None:
            rec.kill()
            rec.wait()
    assert stats.dropped_records == 0 and stats.frames == 5000 * 13
    assert "the controller stopped" in out
    recorded = read_log(rec_path)
    assert control_cycles(recorded) == list(range(5000))
    assert len(recorded[KEYS.can]) == 5000 * 13
    own = read_log(tel.path)  # the controller side's own log: the same payloads
    assert [p for _, p in own[KEYS.control]] == [p for _, p in recorded[KEYS.control]]
    assert [p for _, p in own[KEYS.can]] == [p for _, p in recorded[KEYS.can]]


# --------------------------------------------------------------------------- a real run


def test_every_message_of_a_run_log_validates_against_its_own_schema(
    tmp_path: Path, truth_results: Path
) -> None:
    """A short ``berthil run`` (lock-step): every message of its log, read with the mcap
    library and validated with jsonschema against the schema stored in the file."""
    log = berthil_run(
        tmp_path, truth_results, "--duration-s", "0.3",
        "--set", "controller.safety.stop_hold_s=0.1",
        "--set", "emulator.world.forces=[{profile: step, start_s: 0.1, duration_s: 0.1,"
        " peak_force_n: [0.2, 0.0, 0.0]}]",
    )  # fmt: skip
    counts: Counter[str] = Counter()
    with open(log, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        names = {s.name for s in summary.schemas.values()}
        assert names == set(SCHEMA_NAMES.values()) - {"berthil.CanFrameBatch"}
        validators = {
            sid: jsonschema.Draft202012Validator(json.loads(s.data))
            for sid, s in summary.schemas.items()
        }
        events = []
        for schema, channel, message in reader.iter_messages():
            assert schema is not None and schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            validators[schema.id].validate(json.loads(message.data))
            counts[channel.topic] += 1
            if channel.topic == KEYS.events:
                events.append(json.loads(message.data))
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name for a in reader.iter_attachments()}
    running = round(0.3 * 500)
    assert counts[KEYS.control] >= running + round(0.1 * 500)  # running, then the hold
    assert counts[KEYS.truth] == pytest.approx(counts[KEYS.control] / 10, abs=1)
    assert counts[KEYS.drives] == pytest.approx(counts[KEYS.control] / 20, abs=1)
    assert counts[KEYS.can] > 9 * counts[KEYS.control]
    assert [(e["kind"], e["name"]) for e in events] == [
        ("state", "enabling"),
        ("state", "running"),
        ("phase", "force_step#1 start"),
        ("phase", "force_step#1 end"),
        ("stop", "finished"),
        ("state", "stopping"),
        ("state", "idle"),
    ]
    session = metadata["session"]
    assert session["seed"] == "7" and session["robot"] == "bert2"
    assert session["mode"] == "lockstep" and session["robot_model"] == "bert2_left_arm"
    assert {"berthil", "mcap", "mujoco", "git_revision"} <= set(metadata["berthil"])
    assert attachments >= {
        "config.yaml", "calibration.json", "bridge_calibration.yaml",
        "gravity_parameters.yaml", "model.xml", "bert2.dbc", "drive_params.yaml",
    }  # fmt: skip


def test_a_real_time_run_logs_each_cycles_lateness_from_the_deadline_monitor(
    tmp_path: Path,
) -> None:
    """``lateness_s`` of each control sample is the deadline monitor's lateness of that
    cycle's SYNC (the first cycle, from the bring-up, has none: 0)."""
    from loop_helpers import truth_estimator

    from berthil.loop.controller import ControllerLoop
    from berthil.loop.telemetry import TelemetryObserver
    from berthil.model import ArmModel
    from berthil.session import LockstepSession, RealtimeSession

    cfg = telemetry_config(tmp_path, "controller.safety.stop_hold_s=0.1", zenoh=False)
    model = ArmModel.from_mjcf()
    with LockstepSession.from_config(cfg) as lockstep:
        force = truth_estimator(cfg, lockstep, model, n_poses=40)
    # A host stall of a few periods ends a real-time run here with feedback_lost (the
    # safety reaction); what is checked is the logged lateness, so a run cut short by one
    # is run again (at most three times).
    for attempt in range(3):
        run_cfg = telemetry_config(
            tmp_path / str(attempt), "controller.safety.stop_hold_s=0.1", zenoh=False
        )
        with RealtimeSession.from_config(run_cfg, emulator="thread") as session:
            tel = Telemetry.from_config(run_cfg, clock=session.clock, joint_names=model.joint_names)
            try:
                loop = ControllerLoop(
                    session,
                    model,
                    run_cfg,
                    force,
                    observers=[TelemetryObserver.for_session(tel, session)],
                )
                loop.run(0.3)
            finally:
                tel.close()
            monitored = session.deadline.samples().tolist()
        logged = [json.loads(p)["lateness_s"] for _, p in read_log(tel.path)[KEYS.control]]  # type: ignore[arg-type]
        if len(logged) >= 0.3 * 500:
            break
    assert len(logged) >= 0.3 * 500
    assert logged[0] == 0.0 and logged[1:] == monitored[: len(logged) - 1]
    assert all(x > 0.0 for x in logged[1:])  # a SYNC never goes out before its deadline


class _CopyObserver:
    """Copies, in the cycle, the values the telemetry observer only keeps references to."""

    def __init__(self) -> None:
        self.rows: list[dict[str, Any]] = []

    def on_cycle(self, loop: Any, fb: Any, current_ma: Any) -> None:
        ctl, est = loop.controller, loop.estimator
        norm = lambda m: float(np.linalg.norm(np.array(m, dtype=float)))  # noqa: E731
        self.rows.append(
            {
                "cycle": fb.cycle, "t_s": fb.t_s, "state": loop.state.value,
                "q_rad": fb.q_rad.tolist(), "v_rad_s": fb.v_rad_s.tolist(),
                "x_m": list(ctl.x_m), "x_r_m": list(loop.x_r_m), "x_d_m": list(ctl.x_d_m),
                "f_ext_n": list(est.f_ext_n), "tau_measured_n_m": list(est.torque_measured_n_m),
                "tau_gravity_n_m": list(est.torque_gravity_n_m),
                "current_ma": [float(x) for x in current_ma],
                "applied_current_ma": [float(x) for x in fb.applied_current_ma],
                "saturated": fb.current_limit_active.tolist(), "c": ctl.c, "dz": ctl.dz_n,
                "f_hat_norm": norm(ctl.f_hat), "a_hat_norm": norm(ctl.a_hat),
                "b_hat_norm": norm(ctl.b_hat), "k_hat_norm": norm(ctl.k_hat),
            }
        )  # fmt: skip

    def on_state(self, *args: Any) -> None:
        pass


def test_every_logged_control_value_is_the_one_of_its_own_cycle(tmp_path: Path) -> None:
    """The observer keeps only references in the cycle and reads them at the flush: every
    logged ``…/control`` value equals a copy taken in its cycle (nothing the loop changed
    in place afterwards; a push makes the values move), through the hold of the stop."""
    from loop_helpers import truth_estimator

    from berthil.loop.controller import ControllerLoop
    from berthil.loop.telemetry import TelemetryObserver
    from berthil.model import ArmModel
    from berthil.session import LockstepSession

    cfg = telemetry_config(
        tmp_path, "controller.safety.stop_hold_s=0.04", "emulator.world.forces=[{profile: step,"
        " start_s: 0.02, duration_s: 0.1, peak_force_n: [0.0, 1.5, 0.0]}]", zenoh=False,
    )  # fmt: skip
    model = ArmModel.from_mjcf()
    copies = _CopyObserver()
    with LockstepSession.from_config(cfg) as session:
        force = truth_estimator(cfg, session, model, n_poses=40)
        tel = Telemetry.from_config(cfg, clock=session.clock, joint_names=model.joint_names)
        observers = [TelemetryObserver.for_session(tel, session), copies]
        try:
            ControllerLoop(session, model, cfg, force, observers=observers).run(0.12)
        finally:
            stats = tel.close()
    logged = [json.loads(p) for _, p in read_log(tel.path)[KEYS.control]]  # type: ignore[arg-type]
    assert stats.dropped_records == 0 and len(logged) == len(copies.rows) > 60
    assert {r["state"] for r in copies.rows} == {"running", "stopping"}
    assert len({tuple(r["f_ext_n"]) for r in copies.rows}) > 30  # the values do move
    norms = ("f_hat_norm", "a_hat_norm", "b_hat_norm", "k_hat_norm")
    for got, want in zip(logged, copies.rows, strict=True):
        assert {k: got[k] for k in want if k not in norms} == {
            k: v for k, v in want.items() if k not in norms
        }
        assert [got[k] for k in norms] == pytest.approx([want[k] for k in norms], rel=1e-12)


def test_runs_started_in_the_same_second_get_their_own_session_files(tmp_path: Path) -> None:
    when = datetime(2026, 12, 16, 12, 0, 0, tzinfo=timezone.utc)
    folder = tmp_path / "sessions"
    paths = [claim_session_path(folder, "bert2", when) for _ in range(3)]
    assert [p.name for p in paths] == [
        "20261216T120000Z_bert2.mcap",
        "20261216T120000Z_bert2_2.mcap",
        "20261216T120000Z_bert2_3.mcap",
    ]
    assert all(p.exists() for p in paths)  # claimed: another process cannot take them
    record = claim_session_path(folder, "bert2", when, "_record")
    assert record.name == "20261216T120000Z_bert2_record.mcap"
    blocked = tmp_path / "a_file"
    blocked.write_text("")
    with pytest.raises(TelemetryError, match="a_file"):
        claim_session_path(blocked / "sessions", "bert2", when)


def test_the_monitor_reports_no_rate_until_it_has_measured_one() -> None:
    from berthil.telemetry.monitor import MonitorState

    state = MonitorState()
    assert state.snapshot()["rate_hz"] is None  # not 0 Hz: nothing measured yet
    state.update_rate(now_s=10.0)
    assert state.snapshot()["rate_hz"] is None
    state.controls = 250  # as 250 samples would have counted
    state.update_rate(now_s=10.5)
    assert state.snapshot()["rate_hz"] == 500.0
