"""The DBC and the EDS describe exactly the frames the codec encodes.

cantools reads ``drivers/bert2.dbc`` and canopen reads ``drivers/bert2_drive.eds``;
both must agree with the codec's layouts bit for bit, and cantools/canopen
decoding our frames must give our values.
"""

from __future__ import annotations

import math
import subprocess
import sys
import uuid
from typing import Any

import canopen
import cantools
import pytest
from crc_reference import crc8_bitwise
from hypothesis import given, settings
from hypothesis import strategies as st

from berthil.paths import DRIVERS_DIR
from berthil.protocol import codec
from berthil.protocol.codec import (
    LAYOUT_COMMAND,
    LAYOUT_EMCY,
    LAYOUT_FEEDBACK_FAST,
    LAYOUT_FEEDBACK_SLOW,
    LAYOUT_HEARTBEAT,
    LAYOUT_NMT,
    FrameLayout,
)

DBC_PATH = DRIVERS_DIR / "bert2.dbc"
EDS_PATH = DRIVERS_DIR / "bert2_drive.eds"
NODES = (1, 2, 3, 4)

# Which DBC signals carry each codec field, LSB first (flag fields are split into 1-bit signals).
DBC_SIGNALS: dict[str, dict[str, list[str]]] = {
    "command": {
        "current_ma": ["CurrentSetpoint"],
        "control": ["EnableOperation", "QuickStop", "FaultReset", "SwitchOn"],
        "alive": ["AliveCounter"],
        "crc": ["CRC"],
    },
    "feedback_fast": {
        "position_counts": ["Position"],
        "velocity_mrad_s": ["Velocity"],
        "bridge_counts": ["BridgeRaw"],
        "status": ["OperationEnabled", "Fault", "CurrentLimitActive", "WatchdogExpired"],
        "alive": ["AliveCounter"],
        "crc": ["CRC"],
    },
    "feedback_slow": {
        "current_ma": ["AppliedCurrent"],
        "statusword": ["Statusword"],
        "alive": ["AliveCounter"],
        "reserved": ["Reserved"],
        "crc": ["CRC"],
    },
    "emcy": {
        "error_code": ["ErrorCode"],
        "error_register": ["ErrorRegister"],
        "manufacturer": ["ManufacturerData"],
    },
    "heartbeat": {"state": ["NMT_State"]},
    "nmt": {"command": ["NMT_Command"], "node_id": ["NMT_NodeId"]},
}

# (COB-ID base, DBC message name pattern, layout); NMT has the fixed id 0.
PER_NODE: dict[str, tuple[int, str, FrameLayout]] = {
    "command": (0x200, "BERT2_Command_N{}", LAYOUT_COMMAND),
    "feedback_fast": (0x180, "BERT2_FeedbackFast_N{}", LAYOUT_FEEDBACK_FAST),
    "feedback_slow": (0x280, "BERT2_FeedbackSlow_N{}", LAYOUT_FEEDBACK_SLOW),
    "emcy": (0x080, "EMCY_N{}", LAYOUT_EMCY),
    "heartbeat": (0x700, "Heartbeat_N{}", LAYOUT_HEARTBEAT),
}

# PDO mapping object and the object each codec field is mapped from.
EDS_PDOS: dict[str, tuple[int, int, dict[str, int]]] = {
    "command": (
        0x1400,
        0x1600,
        {"current_ma": 0x2030, "control": 0x2110, "alive": 0x2111, "crc": 0x2112},
    ),
    "feedback_fast": (
        0x1800,
        0x1A00,
        {
            "position_counts": 0x2100,
            "velocity_mrad_s": 0x2101,
            "bridge_counts": 0x2102,
            "status": 0x2103,
            "alive": 0x2104,
            "crc": 0x2105,
        },
    ),
    "feedback_slow": (
        0x1801,
        0x1A01,
        {
            "current_ma": 0x2106,
            "statusword": 0x6041,
            "alive": 0x2107,
            "reserved": 0x2108,
            "crc": 0x2109,
        },
    ),
}

_DB: Any = cantools.database.load_file(str(DBC_PATH), strict=True)
"""Loaded once (strict) for the property tests; the fixture hands out the same object."""

SIGNED_TYPES = {0x2: 8, 0x3: 16, 0x4: 32}
UNSIGNED_TYPES = {0x1: 1, 0x5: 8, 0x6: 16, 0x7: 32}


@pytest.fixture(scope="module")
def db() -> Any:
    return _DB


@pytest.fixture(scope="module")
def od() -> Any:
    return canopen.import_od(str(EDS_PATH), node_id=1)


def to_signals(kind: str, fields: dict[str, int]) -> dict[str, int]:
    """Codec field values -> raw DBC signal values (flag fields split bit by bit)."""
    signals: dict[str, int] = {}
    for field, names in DBC_SIGNALS[kind].items():
        if len(names) == 1:
            signals[names[0]] = fields[field]
        else:
            for bit, name in enumerate(names):
                signals[name] = (fields[field] >> bit) & 1
    return signals


# --------------------------------------------------------------------------- DBC structure


def test_dbc_has_every_frame_with_senders(db: Any) -> None:
    assert {node.name for node in db.nodes} == {"MASTER", "DRIVE1", "DRIVE2", "DRIVE3", "DRIVE4"}
    sync = db.get_message_by_name("SYNC")
    assert (sync.frame_id, sync.length, sync.senders, sync.signals) == (0x080, 0, ["MASTER"], [])
    nmt = db.get_message_by_name("NMT")
    assert (nmt.frame_id, nmt.length, nmt.senders) == (0x000, 2, ["MASTER"])
    for kind, (base, name, layout) in PER_NODE.items():
        for node in NODES:
            message = db.get_message_by_frame_id(base + node)
            assert message.name == name.format(node)
            assert message.length == layout.dlc
            assert not message.is_extended_frame
            drive, master = f"DRIVE{node}", "MASTER"
            sender, receiver = (master, drive) if kind == "command" else (drive, master)
            assert message.senders == [sender]
            for signal in message.signals:
                assert signal.receivers == [receiver], (message.name, signal.name)
            assert message.comment, message.name
            for signal in message.signals:
                assert signal.comment, (message.name, signal.name)
    assert len(db.messages) == 2 + len(PER_NODE) * len(NODES)


def _check_signals_match_layout(kind: str, message: Any, layout: FrameLayout) -> None:
    by_name = {signal.name: signal for signal in message.signals}
    assert set(by_name) == {n for names in DBC_SIGNALS[kind].values() for n in names}
    for field in layout.fields:
        names = DBC_SIGNALS[kind][field.name]
        start = field.start_bit
        for name in names:
            signal = by_name[name]
            assert signal.byte_order == "little_endian"
            assert signal.start == start, (message.name, name)
            start += signal.length
        assert start == field.start_bit + field.bit_length, (message.name, field.name)
        if len(names) == 1:
            assert by_name[names[0]].is_signed == field.signed, (message.name, field.name)
        else:
            assert all(by_name[n].length == 1 for n in names)


def test_dbc_signal_layout_equals_codec_layout(db: Any) -> None:
    for kind, (base, _, layout) in PER_NODE.items():
        for node in NODES:
            _check_signals_match_layout(kind, db.get_message_by_frame_id(base + node), layout)
    _check_signals_match_layout("nmt", db.get_message_by_frame_id(0), LAYOUT_NMT)


def test_dbc_scaling_and_units(db: Any) -> None:
    for node in NODES:
        fast = db.get_message_by_frame_id(0x180 + node)
        position = fast.get_signal_by_name("Position")
        assert position.unit == "rad"
        assert position.scale == pytest.approx(2 * math.pi / 2**17, rel=1e-15)
        assert position.offset == 0
        velocity = fast.get_signal_by_name("Velocity")
        assert (velocity.scale, velocity.unit) == (0.001, "rad/s")
        bridge = fast.get_signal_by_name("BridgeRaw")
        assert (bridge.scale, bridge.unit) == (1, "counts")
        command = db.get_message_by_frame_id(0x200 + node)
        current = command.get_signal_by_name("CurrentSetpoint")
        assert (current.scale, current.unit, current.minimum, current.maximum) == (
            1,
            "mA",
            -codec.CURRENT_MA_VALID,
            codec.CURRENT_MA_VALID,
        )
        slow = db.get_message_by_frame_id(0x280 + node)
        assert slow.get_signal_by_name("AppliedCurrent").unit == "mA"


def test_dbc_value_tables(db: Any) -> None:
    def choices(frame_id: int, signal: str) -> dict[int, str]:
        found = db.get_message_by_frame_id(frame_id).get_signal_by_name(signal).choices
        return {int(k): str(v) for k, v in found.items()}

    for node in NODES:
        assert set(choices(0x700 + node, "NMT_State")) == {int(s) for s in codec.NmtState}
        assert set(choices(0x080 + node, "ErrorCode")) == {int(c) for c in codec.EmcyCode}
        for signal in ("OperationEnabled", "Fault", "CurrentLimitActive", "WatchdogExpired"):
            assert set(choices(0x180 + node, signal)) == {0, 1}
        assert choices(0x200 + node, "EnableOperation") == {1: "Enable", 0: "Disable"}
        for signal in ("QuickStop", "FaultReset"):
            assert set(choices(0x200 + node, signal)) == {0, 1}
    assert set(choices(0, "NMT_Command")) == {int(c) for c in codec.NmtCommand}


# --------------------------------------------------------------------------- DBC vs codec values

dbc_nodes = st.sampled_from(NODES)
int16 = st.integers(-0x8000, 0x7FFF)
alive = st.integers(0, 15)


@st.composite
def frames(draw: st.DrawFn) -> tuple[str, int, dict[str, int], bytes]:
    """A random frame: kind, node, codec field values (with CRC) and our encoding."""
    kind = draw(st.sampled_from(["command", "feedback_fast", "feedback_slow", "emcy", "heartbeat"]))
    node = draw(dbc_nodes)
    if kind == "command":
        fields = {
            "current_ma": draw(int16),
            "control": draw(st.integers(0, 15).filter(lambda c: c & 9 != 1)),
            "alive": draw(alive),
        }
        data = codec.encode_command(node, fields["current_ma"], fields["control"], fields["alive"])
    elif kind == "feedback_fast":
        fields = {
            "position_counts": draw(st.integers(-(1 << 17), (1 << 17) - 1)),
            "velocity_mrad_s": draw(st.integers(-8192, 8191)),
            "bridge_counts": draw(int16),
            "status": draw(st.integers(0, 15)),
            "alive": draw(alive),
        }
        data = codec.encode_feedback_fast(node, *fields.values())
    elif kind == "feedback_slow":
        fields = {
            "current_ma": draw(int16),
            "statusword": draw(st.integers(0, 0xFFFF)),
            "alive": draw(alive),
        }
        data = codec.encode_feedback_slow(node, *fields.values())
        fields["reserved"] = 0
    elif kind == "emcy":
        manufacturer = draw(st.binary(min_size=5, max_size=5))
        fields = {
            "error_code": draw(st.integers(0, 0xFFFF)),
            "error_register": draw(st.integers(0, 255)),
        }
        data = codec.encode_emcy(node, fields["error_code"], fields["error_register"], manufacturer)
        fields["manufacturer"] = int.from_bytes(manufacturer, "little")
    else:
        fields = {"state": int(draw(st.sampled_from(list(codec.NmtState))))}
        data = codec.encode_heartbeat(node, fields["state"])
    if kind in ("command", "feedback_fast", "feedback_slow"):
        fields["crc"] = data[-1]
    return kind, node, fields, data


@given(frames())
def test_cantools_decodes_our_frames_to_our_values(
    frame: tuple[str, int, dict[str, int], bytes],
) -> None:
    kind, node, fields, data = frame
    base = PER_NODE[kind][0]
    decoded = _DB.decode_message(base + node, data, scaling=False, decode_choices=False)
    assert decoded == to_signals(kind, fields)


@given(frames())
def test_cantools_encoding_equals_ours(frame: tuple[str, int, dict[str, int], bytes]) -> None:
    kind, node, fields, data = frame
    base = PER_NODE[kind][0]
    message = _DB.get_message_by_frame_id(base + node)
    signals = to_signals(kind, fields)
    if "CRC" in signals:
        # Encode with CRC 0, then compute the E2E CRC independently over id + payload.
        unprotected = message.encode({**signals, "CRC": 0}, scaling=False, strict=False)
        cob_id = base + node
        signals["CRC"] = crc8_bitwise(bytes((cob_id & 0xFF, cob_id >> 8)) + unprotected[:-1])
    assert message.encode(signals, scaling=False, strict=False) == data


def test_cantools_scaled_decoding_gives_si_units() -> None:
    data = codec.encode_feedback_fast(2, 1 << 16, -1234, 77, 1, 0)
    decoded = _DB.decode_message(0x182, data)
    assert decoded["Position"] == pytest.approx(math.pi)
    assert decoded["Velocity"] == pytest.approx(-1.234)
    assert decoded["OperationEnabled"] == "Active"


def _candump_lines(log_format: bool) -> str:
    frames_ = [
        (0x080, codec.encode_sync()),
        (0x201, codec.encode_command(1, 1500, 9, 3)),
        (0x181, codec.encode_feedback_fast(1, 1 << 16, -1234, -300, 5, 7)),
        (0x282, codec.encode_feedback_slow(2, -2000, 0x0807, 9)),
        (0x083, codec.encode_emcy(3, codec.EmcyCode.RPDO_TIMEOUT, 0x11)),
        (0x704, codec.encode_heartbeat(4, codec.NmtState.OPERATIONAL)),
    ]
    lines = []
    for k, (can_id, data) in enumerate(frames_):
        if log_format:
            lines.append(f"(1700000000.{k:06d}) vcan0 {can_id:03X}#{data.hex().upper()}")
        else:
            payload = " ".join(f"{b:02X}" for b in data)
            lines.append(f"  vcan0  {can_id:03X}   [{len(data)}]  {payload}")
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("log_format", [False, True], ids=["candump", "candump-log"])
def test_cantools_cli_decodes_candump(log_format: bool) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC_PATH)],
        input=_candump_lines(log_format),
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    )
    out = result.stdout
    assert "SYNC()" in out
    assert "BERT2_Command_N1(CurrentSetpoint: 1500 mA, EnableOperation: Enable" in out
    assert "BERT2_FeedbackFast_N1(Position: 3.14159" in out
    assert "Velocity: -1.234 rad/s" in out
    assert "BERT2_FeedbackSlow_N2(AppliedCurrent: -2000 mA, Statusword: 2055" in out
    assert "EMCY_N3(ErrorCode: RpdoTimeout" in out
    assert "Heartbeat_N4(NMT_State: Operational)" in out


# --------------------------------------------------------------------------- EDS


def _mapping(od: Any, mapping_index: int) -> list[tuple[int, int, int, int]]:
    """(object index, subindex, start bit, bit length) of each mapping entry, in order."""
    record = od[mapping_index]
    count = record[0].default
    entries = []
    start = 0
    for sub in range(1, count + 1):
        value = record[sub].default
        index, subindex, length = value >> 16, (value >> 8) & 0xFF, value & 0xFF
        entries.append((index, subindex, start, length))
        start += length
    return entries


def test_eds_loads_with_identity_and_communication_objects(od: Any) -> None:
    identity = od[0x1018]
    assert identity[0].default == 4
    for sub in (1, 2, 3, 4):
        assert isinstance(identity[sub].default, int), sub
    assert identity[1].default == od.device_information.vendor_number
    assert identity[2].default == od.device_information.product_number
    assert identity[3].default == od.device_information.revision_number
    assert od[0x1000].default is not None
    assert od[0x1001].default == 0
    assert od[0x1005].default == 0x080
    assert od[0x1014].default == 0x081
    assert od[0x1016][1].data_type == 0x7
    assert od[0x1017].default == codec.HEARTBEAT_PRODUCER_TIME_MS_DEFAULT == 100
    assert od[0x1200][1].default == 0x601 and od[0x1200][2].default == 0x581
    assert od.device_information.nr_of_RXPDO == 1
    assert od.device_information.nr_of_TXPDO == 2
    assert 1_000_000 in od.device_information.allowed_baudrates


def test_eds_pdo_communication_parameters(od: Any) -> None:
    assert od[0x1400][1].default == 0x201
    assert od[0x1800][1].default == 0x181
    assert od[0x1800][2].default == 1
    assert od[0x1801][1].default == 0x281
    assert od[0x1801][2].default == codec.TPDO2_EVERY_N_SYNC_DEFAULT == 50
    od3 = canopen.import_od(str(EDS_PATH), node_id=3)
    assert (od3[0x1400][1].default, od3[0x1800][1].default, od3[0x1801][1].default) == (
        0x203,
        0x183,
        0x283,
    )


def test_eds_drive_parameters(od: Any) -> None:
    assert od[0x2200].default == codec.POSITION_COUNTS_PER_REV == 2**17
    assert od[0x2201].default == codec.COMMAND_WATCHDOG_MS_DEFAULT == 20
    assert od[0x2202].default == codec.CURRENT_LIMIT_MA_DEFAULT == 3000
    assert od[0x2203].default == 16
    for index in (0x2204, 0x2205, 0x2206, 0x2207, 0x2208):
        assert od[index].default > 0
    assert od[0x2206].data_type == 0x7 and od[0x2207].data_type == 0x7
    for index in range(0x2200, 0x2209):
        name = od[index].name
        assert "[" in name and "]" in name, f"0x{index:04X} {name!r} has no unit"


@pytest.mark.parametrize("kind", sorted(EDS_PDOS))
def test_eds_pdo_mapping_equals_codec_and_dbc(od: Any, kind: str, db: Any) -> None:
    _, mapping_index, objects = EDS_PDOS[kind]
    base, _, layout = PER_NODE[kind]
    entries = _mapping(od, mapping_index)
    assert [(e[2], e[3]) for e in entries] == [(f.start_bit, f.bit_length) for f in layout.fields]
    assert entries[-1][2] + entries[-1][3] == 8 * layout.dlc
    for (index, subindex, _, length), field in zip(entries, layout.fields, strict=True):
        assert (index, subindex) == (objects[field.name], 0), field.name
        variable = od[index]
        assert variable.pdo_mappable, f"0x{index:04X}"
        if field.signed:
            assert length <= SIGNED_TYPES[variable.data_type], field.name
        else:
            assert length <= UNSIGNED_TYPES[variable.data_type], field.name
    # And the DBC: signal groups in start-bit order give the same (start, length) sequence.
    message = db.get_message_by_frame_id(base + 1)
    by_name = {s.name: s for s in message.signals}
    dbc_spans = []
    for field in layout.fields:
        names = DBC_SIGNALS[kind][field.name]
        dbc_spans.append((by_name[names[0]].start, sum(by_name[n].length for n in names)))
    assert dbc_spans == [(e[2], e[3]) for e in entries]


@settings(max_examples=50, deadline=None)
@given(frames())
def test_canopen_pdo_decoding_equals_codec(frame: tuple[str, int, dict[str, int], bytes]) -> None:
    kind, node, fields, data = frame
    if kind not in ("feedback_fast", "feedback_slow"):
        return
    remote = canopen.RemoteNode(node, str(EDS_PATH))
    canopen.Network().add_node(remote)  # never connected: PDO decoding only
    remote.tpdo.read(from_od=True)
    pdo = remote.tpdo[1 if kind == "feedback_fast" else 2]
    assert pdo.cob_id == PER_NODE[kind][0] + node
    pdo.on_message(pdo.cob_id, data, 0.0)
    layout = PER_NODE[kind][2]
    for variable, field in zip(pdo.map, layout.fields, strict=True):
        expected = fields[field.name]
        if field.signed and field.bit_length % 8 and expected == -(1 << (field.bit_length - 1)):
            # canopen 2.4 sign-extends a sub-byte-width field only above 2^(n-1), so the
            # most negative value comes back positive; either reading is accepted here.
            assert variable.raw in (expected, -expected), field.name
        else:
            assert variable.raw == expected, field.name


def test_eds_serves_sdo_through_canopen_local_node() -> None:
    channel = f"berthil-eds-{uuid.uuid4().hex}"
    drive_net, master_net = canopen.Network(), canopen.Network()
    for net in (drive_net, master_net):
        net.NOTIFIER_CYCLE = 0.05  # disconnect() waits up to one notifier cycle (default 1 s)
    drive_net.connect(interface="virtual", channel=channel)
    master_net.connect(interface="virtual", channel=channel)
    try:
        drive = canopen.LocalNode(2, str(EDS_PATH))
        drive_net.add_node(drive)
        master = canopen.RemoteNode(2, str(EDS_PATH))
        master_net.add_node(master)
        master.sdo.RESPONSE_TIMEOUT = 2.0
        assert master.sdo[0x2201].raw == 20
        assert master.sdo[0x1018][1].raw == drive.object_dictionary[0x1018][1].default
        master.sdo[0x2202].raw = 2500
        assert drive.sdo[0x2202].raw == 2500
    finally:
        master_net.disconnect()
        drive_net.disconnect()
