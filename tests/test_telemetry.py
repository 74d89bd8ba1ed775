"""Telemetry over Zenoh and MCAP session logs: the acceptance tests of issue 11.

Each test uses its own free TCP port on 127.0.0.1 and its own virtual CAN channel.
Logs are read back with the ``mcap`` library only (not berthil's reader) where the
test is about the file.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import can
import jsonschema
import pytest
from mcap.reader import make_reader

from berthil.clock import ManualClock
from berthil.telemetry.facade import Telemetry
from berthil.telemetry.keys import KeySpace
from berthil.telemetry.schemas import SCHEMA_NAMES, json_schema
from tests.telemetry_helpers import (
    JOINTS,
    endpoint,
    run_emulated_arm,
    synthetic_control,
    telemetry_config,
)

KEYS = KeySpace("bert2")


def read_log(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """``topic -> [(log_time, payload)]`` in file order, with the mcap library only."""
    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((message.log_time, message.data))
    return out


def control_cycles(log: dict[str, list[tuple[int, bytes]]]) -> list[int]:
    return [json.loads(p)["cycle"] for _, p in log.get(KEYS.control, [])]


# --------------------------------------------------------------------------- schemas


def test_every_schema_is_named_inlined_and_accepts_its_own_messages() -> None:
    sample = synthetic_control(3, 0.006)
    schema = json_schema(type(sample))
    assert schema["title"] == "berthil.ControlSample"
    assert "$defs" not in json.dumps(schema) and "$ref" not in json.dumps(schema)
    from berthil.telemetry.schemas import encode

    jsonschema.validate(json.loads(encode(sample)), schema)
    bad = json.loads(encode(sample))
    bad["x_m"] = "not a vector"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, schema)
    assert set(SCHEMA_NAMES.values()) >= {"foxglove.JointStates", "berthil.CanFrame"}


# --------------------------------------------------------------------------- zenoh


def test_a_subscriber_in_another_process_receives_every_control_sample(tmp_path: Path) -> None:
    """10 s of lock-step cycles at 500 Hz (5000 samples, with 13 frames each) reach
    ``berthil record`` in another process: counts and cycle numbers match, none lost."""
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
            tel.publish_control(synthetic_control(k, clock.now_s()))
            while time.perf_counter() < t0 + (k + 1) * 0.0004:  # 2.5x real time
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


# --------------------------------------------------------------------------- emulated arm

EMULATED = (
    "bus.tpdo2_every_n_syncs=5",
    "driver.stop_cycles=3",
    "telemetry.drives_every_n_cycles=3",
    "telemetry.truth_every_n_cycles=2",
)


@pytest.fixture(scope="module")
def emulated_logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Counter[str]]:
    """Two lock-step runs of the emulated arm with the same inputs (150 cycles each), and
    the frames a separate python-can listener counted on the first run's channel."""
    paths = []
    listened: Counter[str] = Counter()
    channel = f"tel{os.getpid()}emulated"
    for run in range(2):
        tmp = tmp_path_factory.mktemp(f"run{run}")
        cfg = telemetry_config(tmp, *EMULATED, zenoh=False, channel=channel)
        listener = can.Bus(interface="virtual", channel=cfg.bus.channel)
        try:
            tel = run_emulated_arm(cfg, 150, log_path=tmp / "session.mcap")
            while (msg := listener.recv(0.05)) is not None:
                if run == 0:
                    listened[f"{msg.arbitration_id:03x}:{bytes(msg.data).hex()}"] += 1
        finally:
            listener.shutdown()
        assert tel.stats.dropped_records == 0
        assert tel.path is not None
        paths.append(tel.path)
    return paths[0], paths[1], listened


def test_every_can_frame_the_bus_carried_is_in_the_log(
    emulated_logs: tuple[Path, Path, Counter[str]],
) -> None:
    path, _, listened = emulated_logs
    frames = [json.loads(p) for _, p in read_log(path)[KEYS.can]]
    logged = Counter(f"{f['id']:03x}:{bytes(f['data']).hex()}" for f in frames)
    assert sum(listened.values()) > 150 * 9  # bring-up, SYNCs, TPDOs, RPDOs, shutdown
    assert logged - listened == Counter() and listened - logged == Counter()
    assert len(frames) == sum(listened.values())
    assert {f["direction"] for f in frames} == {"rx", "tx"}
    assert all(f["dlc"] == len(f["data"]) for f in frames)


def test_every_message_in_a_log_validates_against_its_own_schema(
    emulated_logs: tuple[Path, Path, Counter[str]],
) -> None:
    path = emulated_logs[0]
    counts: Counter[str] = Counter()
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        names = {s.name for s in summary.schemas.values()}
        assert names == set(SCHEMA_NAMES.values()) - {"berthil.CanFrameBatch"}
        validators = {
            sid: jsonschema.Draft202012Validator(json.loads(s.data))
            for sid, s in summary.schemas.items()
        }
        for schema, channel, message in reader.iter_messages():
            assert schema is not None and schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            validators[schema.id].validate(json.loads(message.data))
            counts[channel.topic] += 1
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name for a in reader.iter_attachments()}
    assert counts[KEYS.control] == 150
    assert counts[KEYS.drives] == 50 and counts[KEYS.truth] == 75
    assert counts[KEYS.events] == 3 and counts[KEYS.joint_states] == 15
    assert metadata["session"]["seed"] == "7" and metadata["session"]["robot"] == "bert2"
    assert {"berthil", "mcap", "git_revision"} <= set(metadata["berthil"])
    assert {"config.yaml", "model.xml", "bert2.dbc", "drive_params.yaml"} <= attachments


def test_two_runs_with_the_same_inputs_log_identical_payloads(
    emulated_logs: tuple[Path, Path, Counter[str]],
) -> None:
    first, second = (read_log(p) for p in emulated_logs[:2])
    assert first.keys() == second.keys()
    for topic in first:
        # log times carry each run's wall-clock start, and so does the joint states'
        # Foxglove time stamp; nothing else may differ
        a, b = ([json.loads(p) for _, p in log[topic]] for log in (first, second))
        if topic == KEYS.joint_states:
            a, b = ([m["joints"] for m in x] for x in (a, b))
        else:
            assert [p for _, p in first[topic]] == [p for _, p in second[topic]], topic
        assert a == b, topic
    truth = [json.loads(p) for _, p in first[KEYS.truth]]
    assert any(abs(v) > 0 for t in truth for v in t["q_rad"])
