"""The frame codec: CRC, round trips, bit layout, range checks, bad frames, alive counters."""

from __future__ import annotations

import ast
import math
import re
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from crc_reference import crc8_bitwise
from hypothesis import given
from hypothesis import strategies as st

from berthil.errors import ProtocolError
from berthil.protocol import codec, crc, ids
from berthil.protocol.codec import (
    LAYOUT_COMMAND,
    LAYOUT_FEEDBACK_FAST,
    LAYOUT_FEEDBACK_SLOW,
    AliveCounter,
    AliveCounterCheck,
    CounterStatus,
    CycleCodec,
    FrameLayout,
    RejectReason,
)
from berthil.protocol.ids import FrameKind

PROTOCOL_DIR = Path(codec.__file__).parent

# --------------------------------------------------------------------------- independent helpers


def e2e_bitwise(cob_id: int, payload: bytes) -> int:
    return crc8_bitwise(bytes((cob_id & 0xFF, cob_id >> 8)) + payload)


def pack_by_layout(layout: FrameLayout, values: dict[str, int]) -> bytes:
    """Pack field values at the layout's bit positions (two's complement for signed)."""
    word = 0
    for field in layout.fields:
        value = values[field.name]
        if field.signed:
            assert -(1 << (field.bit_length - 1)) <= value < (1 << (field.bit_length - 1))
        else:
            assert 0 <= value < (1 << field.bit_length)
        word |= (value & ((1 << field.bit_length) - 1)) << field.start_bit
    return word.to_bytes(layout.dlc, "little")


def with_crc(layout: FrameLayout, cob_id: int, values: dict[str, int]) -> bytes:
    """The frame as the layout says it should be, CRC computed bit by bit."""
    frame = pack_by_layout(layout, {**values, "crc": 0})
    return frame[:-1] + bytes((e2e_bitwise(cob_id, frame[:-1]),))


# --------------------------------------------------------------------------- strategies

nodes = st.integers(1, 127)
int16 = st.integers(-0x8000, 0x7FFF)
alive = st.integers(0, 15)
positions = st.integers(codec.POSITION_COUNTS_MIN, codec.POSITION_COUNTS_MAX)
velocities = st.integers(codec.VELOCITY_MRAD_S_MIN, codec.VELOCITY_MRAD_S_MAX)
controls = st.integers(0, 15).filter(lambda c: c & 0x9 != 0x1)  # enable needs switch on
nibbles = st.integers(0, 15)
words = st.integers(0, 0xFFFF)

# --------------------------------------------------------------------------- CRC


def test_crc8_check_value() -> None:
    assert crc.crc8_sae_j1850(b"123456789") == 0x4B
    assert crc8_bitwise(b"123456789") == 0x4B


def test_crc8_table_is_the_bitwise_crc_of_each_byte() -> None:
    assert len(crc.CRC8_TABLE) == 256
    for byte in range(256):
        # The table holds the CRC register after one byte from a zero register.
        assert crc.CRC8_TABLE[byte] == crc8_bitwise(bytes((byte ^ 0xFF,))) ^ 0xFF


@given(st.binary(max_size=16))
def test_crc8_matches_bitwise(data: bytes) -> None:
    assert crc.crc8_sae_j1850(data) == crc8_bitwise(data)


@given(st.integers(0, 0x7FF), st.binary(max_size=7))
def test_e2e_crc_covers_data_id_low_byte_first(cob_id: int, payload: bytes) -> None:
    assert crc.e2e_crc8(cob_id, payload) == e2e_bitwise(cob_id, payload)
    assert crc.e2e_seed_for_cob_id(cob_id) == crc.e2e_seed(cob_id)


@given(st.integers(0, 0x7FF), st.binary(max_size=7))
def test_crc_residue_over_frame_including_crc_is_constant(cob_id: int, payload: bytes) -> None:
    frame = payload + bytes((crc.e2e_crc8(cob_id, payload),))
    assert crc.crc8_update(crc.e2e_seed(cob_id), frame) == crc.CRC8_RESIDUE


def test_e2e_seed_range() -> None:
    with pytest.raises(ValueError):
        crc.e2e_seed(0x10000)
    with pytest.raises(ValueError):
        crc.e2e_seed_for_cob_id(0x800)


# --------------------------------------------------------------------------- round trips


@given(nodes, int16, controls, alive)
def test_command_round_trip_and_layout(node: int, current: int, control: int, count: int) -> None:
    data = codec.encode_command(node, current, control, count)
    cob_id = 0x200 + node
    assert data == with_crc(
        LAYOUT_COMMAND, cob_id, {"current_ma": current, "control": control, "alive": count}
    )
    assert codec.decode_command(node, data) == (current, control, count)
    assert codec.decode_command(node, bytearray(data)) == (current, control, count)
    assert codec.decode_command(node, memoryview(data)) == (current, control, count)


@given(nodes, positions, velocities, int16, nibbles, alive)
def test_feedback_fast_round_trip_and_layout(
    node: int, position: int, velocity: int, bridge: int, status: int, count: int
) -> None:
    data = codec.encode_feedback_fast(node, position, velocity, bridge, status, count)
    fields = {
        "position_counts": position,
        "velocity_mrad_s": velocity,
        "bridge_counts": bridge,
        "status": status,
        "alive": count,
    }
    assert data == with_crc(LAYOUT_FEEDBACK_FAST, 0x180 + node, fields)
    decoded = codec.decode_feedback_fast(node, data)
    assert decoded._asdict() == fields
    assert decoded.operation_enabled == bool(status & 1)
    assert decoded.watchdog_expired == bool(status & 8)


@given(nodes, int16, words, alive)
def test_feedback_slow_round_trip_and_layout(
    node: int, current: int, word: int, count: int
) -> None:
    data = codec.encode_feedback_slow(node, current, word, count)
    fields = {"current_ma": current, "statusword": word, "alive": count}
    assert data == with_crc(LAYOUT_FEEDBACK_SLOW, 0x280 + node, {**fields, "reserved": 0})
    assert codec.decode_feedback_slow(node, data)._asdict() == fields


@given(nodes, words, st.integers(0, 255), st.binary(min_size=5, max_size=5))
def test_emcy_round_trip(node: int, code: int, register: int, manufacturer: bytes) -> None:
    data = codec.encode_emcy(node, code, register, manufacturer)
    assert len(data) == 8
    assert data[:3] == bytes((code & 0xFF, code >> 8, register))
    assert codec.decode_emcy(node, data) == (code, register, manufacturer)


@given(nodes, st.sampled_from(list(codec.NmtState)))
def test_heartbeat_round_trip(node: int, state: codec.NmtState) -> None:
    data = codec.encode_heartbeat(node, state)
    assert data == bytes((int(state),))
    assert codec.decode_heartbeat(node, data).state == state


@given(st.sampled_from(list(codec.NmtCommand)), st.integers(0, 127))
def test_nmt_round_trip(command: codec.NmtCommand, node: int) -> None:
    data = codec.encode_nmt(command, node)
    assert data == bytes((int(command), node))
    assert codec.decode_nmt(data) == (command, node)


def test_sync_is_empty() -> None:
    assert codec.encode_sync() == b""
    codec.decode_sync(b"")
    with pytest.raises(ProtocolError) as info:
        codec.decode_sync(b"\x01")
    assert info.value.frame_id == 0x080


def test_known_command_bytes() -> None:
    # 1500 mA = 0x05DC, switch on + enable operation, alive 3 -> byte 2 = 0x39;
    # CRC over 01 02 DC 05 39 (drivers/README.md's worked example: 201 [4] DC 05 39 31).
    data = codec.encode_command(1, 1500, codec.CONTROL_ENABLE_OPERATION, 3)
    assert data[:3] == bytes((0xDC, 0x05, 0x39))
    assert data[3] == crc8_bitwise(bytes((0x01, 0x02, 0xDC, 0x05, 0x39))) == 0x31


def test_position_sign_extension_extremes() -> None:
    for position in (codec.POSITION_COUNTS_MIN, -1, 0, 1, codec.POSITION_COUNTS_MAX):
        for velocity in (codec.VELOCITY_MRAD_S_MIN, -1, 0, codec.VELOCITY_MRAD_S_MAX):
            data = codec.encode_feedback_fast(3, position, velocity, -1, 15, 15)
            decoded = codec.decode_feedback_fast(3, data)
            assert (decoded.position_counts, decoded.velocity_mrad_s) == (position, velocity)


# --------------------------------------------------------------------------- encode validation


@pytest.mark.parametrize(
    ("call", "field"),
    [
        (lambda: codec.encode_command(1, 0x8000, 0, 0), "current_ma"),
        (lambda: codec.encode_command(1, -0x8001, 0, 0), "current_ma"),
        (lambda: codec.encode_command(1, 0, 16, 0), "control"),
        (lambda: codec.encode_command(1, 0, -1, 0), "control"),
        (lambda: codec.encode_command(1, 0, 0, 16), "alive"),
        (lambda: codec.encode_feedback_fast(1, 1 << 17, 0, 0, 0, 0), "position_counts"),
        (lambda: codec.encode_feedback_fast(1, 0, 8192, 0, 0, 0), "velocity_mrad_s"),
        (lambda: codec.encode_feedback_fast(1, 0, -8193, 0, 0, 0), "velocity_mrad_s"),
        (lambda: codec.encode_feedback_fast(1, 0, 0, 0x8000, 0, 0), "bridge_counts"),
        (lambda: codec.encode_feedback_fast(1, 0, 0, 0, 16, 0), "status"),
        (lambda: codec.encode_feedback_fast(1, 0, 0, 0, 0, -1), "alive"),
        (lambda: codec.encode_feedback_slow(1, 40000, 0, 0), "current_ma"),
        (lambda: codec.encode_feedback_slow(1, 0, 0x10000, 0), "statusword"),
        (lambda: codec.encode_feedback_slow(1, 0, 0, 99), "alive"),
        (lambda: codec.encode_emcy(1, 0x10000, 0), "error_code"),
        (lambda: codec.encode_emcy(1, 0, 256), "error_register"),
    ],
)
def test_out_of_range_field_is_named(call: object, field: str) -> None:
    with pytest.raises(ProtocolError) as info:
        call()  # type: ignore[operator]
    assert field in str(info.value)
    assert info.value.node_id == 1
    assert info.value.frame_id is not None


def test_enable_operation_without_switch_on_refused() -> None:
    for control in (1, 3, 5, 7):  # CiA 402-like: enable operation needs switch on
        with pytest.raises(ProtocolError, match="needs switch on"):
            codec.encode_command(2, 0, control, 0)
    assert codec.decode_command(2, codec.encode_command(2, 0, 9, 0)).switch_on


@pytest.mark.parametrize("bad", [1.0, math.nan, math.inf, -math.inf, "1", None, 2**70, [1]])
def test_non_int_or_huge_current_refused(bad: object) -> None:
    with pytest.raises(ProtocolError) as info:
        codec.encode_command(4, bad, 0, 0)  # type: ignore[arg-type]
    assert "current_ma" in str(info.value)
    assert info.value.frame_id == 0x204


ENCODER_FIELDS = {
    "command": (
        lambda v: codec.encode_command(1, *v),
        ["current_ma", "control", "alive"],
        [100, 9, 2],
    ),
    "feedback_fast": (
        lambda v: codec.encode_feedback_fast(1, *v),
        ["position_counts", "velocity_mrad_s", "bridge_counts", "status", "alive"],
        [100, -5, 7, 1, 2],
    ),
    "feedback_slow": (
        lambda v: codec.encode_feedback_slow(1, *v),
        ["current_ma", "statusword", "alive"],
        [100, 7, 2],
    ),
}


@pytest.mark.parametrize(
    ("kind", "position"),
    [(kind, i) for kind, (_, names, _) in ENCODER_FIELDS.items() for i in range(len(names))],
)
@pytest.mark.parametrize("bad", [1.0, 0.0, math.nan])
def test_float_refused_in_every_field(kind: str, position: int, bad: float) -> None:
    encode, names, good = ENCODER_FIELDS[kind]
    values: list[object] = list(good)
    values[position] = bad
    with pytest.raises(ProtocolError, match=f"{names[position]} must be an integer"):
        encode(values)
    # The same frame through the cycle codec (alive is its own, so skip that field).
    if names[position] != "alive":
        cycle = CycleCodec((1,))
        args = [v for v, n in zip(values, names, strict=True) if n != "alive"]
        method = {
            "command": cycle.encode_command,
            "feedback_fast": cycle.encode_feedback_fast,
            "feedback_slow": cycle.encode_feedback_slow,
        }[kind]
        with pytest.raises(ProtocolError, match=f"{names[position]} must be an integer"):
            method(0, *args)  # type: ignore[operator]


def test_bool_and_intflag_count_as_integers() -> None:
    assert codec.encode_command(1, 0, 0, True) == codec.encode_command(1, 0, 0, 1)  # alive
    flags = codec.ControlBit.SWITCH_ON | codec.ControlBit.FAULT_RESET
    assert codec.encode_command(1, 0, flags, 0) == codec.encode_command(1, 0, 12, 0)


@pytest.mark.parametrize("bad", [1.5, math.nan, math.inf])
def test_non_int_refused_even_when_saturating(bad: float) -> None:
    with pytest.raises(ProtocolError, match="velocity_mrad_s"):
        codec.encode_feedback_fast(1, 0, bad, 0, 0, 0, saturate=True)  # type: ignore[arg-type]


def test_index_like_integers_accepted() -> None:
    class Index:
        def __index__(self) -> int:
            return 1000

    assert codec.encode_command(1, Index(), 9, 0) == codec.encode_command(1, 1000, 9, 0)  # type: ignore[arg-type]


@pytest.mark.parametrize("node", [0, 128, -1, 1.0, True])
def test_bad_node_id(node: object) -> None:
    for call in (
        lambda: codec.encode_command(node, 0, 0, 0),  # type: ignore[arg-type]
        lambda: codec.decode_feedback_fast(node, bytes(8)),  # type: ignore[arg-type]
        lambda: codec.encode_heartbeat(node, 5),  # type: ignore[arg-type]
        lambda: codec.decode_emcy(node, bytes(8)),  # type: ignore[arg-type]
    ):
        with pytest.raises(ProtocolError, match="node id"):
            call()


@given(
    nodes,
    st.integers(-(1 << 30), 1 << 30),
    st.integers(-(1 << 30), 1 << 30),
    st.integers(-(1 << 30), 1 << 30),
)
def test_saturate_path_clamps(node: int, position: int, velocity: int, bridge: int) -> None:
    data = codec.encode_feedback_fast(node, position, velocity, bridge, 0, 0, saturate=True)
    decoded = codec.decode_feedback_fast(node, data)
    assert decoded.position_counts == codec.saturate_position_counts(position)
    assert decoded.velocity_mrad_s == codec.saturate_velocity_mrad_s(velocity)
    assert decoded.bridge_counts == codec.saturate_bridge_counts(bridge)
    assert decoded.position_counts == min(max(position, -(1 << 17)), (1 << 17) - 1)
    assert decoded.velocity_mrad_s == min(max(velocity, -8192), 8191)
    slow = codec.encode_feedback_slow(node, bridge, 0, 0, saturate=True)
    assert codec.decode_feedback_slow(node, slow).current_ma == codec.saturate_current_ma(bridge)


def test_heartbeat_and_nmt_validation() -> None:
    with pytest.raises(ProtocolError, match="NMT state"):
        codec.encode_heartbeat(1, 0x06)
    with pytest.raises(ProtocolError, match="NMT state") as info:
        codec.decode_heartbeat(1, b"\x06")
    assert (info.value.frame_id, info.value.node_id) == (0x701, 1)
    with pytest.raises(ProtocolError):
        codec.encode_nmt(0x03, 0)
    with pytest.raises(ProtocolError):
        codec.encode_nmt(codec.NmtCommand.START, 128)
    with pytest.raises(ProtocolError):
        codec.decode_nmt(b"\x01\x80")
    with pytest.raises(ProtocolError):
        codec.decode_nmt(b"\x01")
    with pytest.raises(ProtocolError):
        codec.encode_emcy(1, 0, 0, b"\x00" * 4)


# --------------------------------------------------------------------------- bad frames

DECODERS = {
    "command": (codec.decode_command, 0x200, 4),
    "feedback_fast": (codec.decode_feedback_fast, 0x180, 8),
    "feedback_slow": (codec.decode_feedback_slow, 0x280, 6),
    "emcy": (codec.decode_emcy, 0x080, 8),
    "heartbeat": (codec.decode_heartbeat, 0x700, 1),
}


@given(st.sampled_from(sorted(DECODERS)), nodes, st.binary(max_size=9))
def test_wrong_length_raises_with_ids(kind: str, node: int, data: bytes) -> None:
    decode, base, dlc = DECODERS[kind]
    if len(data) == dlc:
        data = data + b"\x00"
    with pytest.raises(ProtocolError, match="data bytes") as info:
        decode(node, data)
    assert info.value.frame_id == base + node
    assert info.value.node_id == node


def _valid_frames(node: int) -> list[tuple[str, bytes]]:
    return [
        ("command", codec.encode_command(node, -1234, 13, 7)),
        ("feedback_fast", codec.encode_feedback_fast(node, 4321, -17, 99, 3, 12)),
        ("feedback_slow", codec.encode_feedback_slow(node, 2999, 0x4807, 1)),
    ]


@given(nodes, st.data())
def test_any_single_bit_flip_raises_crc_error(node: int, data: st.DataObject) -> None:
    for kind, frame in _valid_frames(node):
        decode, base, _ = DECODERS[kind]
        bit = data.draw(st.integers(0, 8 * len(frame) - 1))
        broken = bytearray(frame)
        broken[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(ProtocolError) as info:
            decode(node, bytes(broken))
        # A flip in a reserved bit may be reported as such; everything else is a CRC mismatch.
        assert "CRC" in str(info.value) or "reserved" in str(info.value)
        assert (info.value.frame_id, info.value.node_id) == (base + node, node)


@given(nodes, nodes)
def test_frame_under_another_node_id_fails_crc(node: int, other: int) -> None:
    if node == other:
        return
    for kind, frame in _valid_frames(node):
        decode, base, _ = DECODERS[kind]
        with pytest.raises(ProtocolError, match="CRC") as info:
            decode(other, frame)
        assert info.value.frame_id == base + other


def test_reserved_bits_with_valid_crc_refused() -> None:
    payload = bytes((0, 0, 0x01))  # enable operation without switch on
    frame = payload + bytes((e2e_bitwise(0x201, payload),))
    with pytest.raises(ProtocolError, match="without switch on") as info:
        codec.decode_command(1, frame)
    assert info.value.reason is RejectReason.MALFORMED
    payload = bytes((0, 0, 0, 0, 0x10))
    frame = payload + bytes((e2e_bitwise(0x281, payload),))
    with pytest.raises(ProtocolError, match="reserved"):
        codec.decode_feedback_slow(1, frame)


# --------------------------------------------------------------------------- alive counters


def test_alive_counter_verdicts() -> None:
    check = AliveCounterCheck()
    assert check.expected is None
    first = check.check(9)
    assert first.accepted and first.reason == CounterStatus.FIRST and first.expected is None
    assert check.check(10).reason == CounterStatus.OK
    repeated = check.check(10)
    assert (repeated.accepted, repeated.reason, repeated.expected) == (
        False,
        CounterStatus.REPEATED,
        11,
    )
    assert check.expected == 11  # a rejected frame does not move the expectation
    assert check.check(11).reason == CounterStatus.OK
    skipped = check.check(14)
    assert (skipped.accepted, skipped.reason, skipped.missing) == (False, CounterStatus.SKIPPED, 2)
    assert check.check(12).reason == CounterStatus.OK  # the sender's real next frame
    assert check.check(3).reason == CounterStatus.SKIPPED
    assert check.check(7).reason == CounterStatus.SKIPPED  # no chain: 7 does not follow 3
    resync = check.check(8)  # 7, 8: the sender's sequence really moved on
    assert (resync.accepted, resync.reason, resync.expected) == (True, CounterStatus.RESYNC, 13)
    assert check.check(9).reason == CounterStatus.OK
    assert check.check(10).accepted and check.check(10).reason == CounterStatus.REPEATED
    assert check.check(10).reason == CounterStatus.REPEATED  # a stuck sender never re-syncs
    assert check.check(11).accepted
    check.reset()
    assert check.check(5).reason == CounterStatus.FIRST
    with pytest.raises(ProtocolError):
        check.check(16)


@given(st.lists(alive, min_size=1, max_size=60), st.integers(0, 3))
def test_alive_counter_accept_refuses_what_check_refuses(
    counters: list[int], max_lost: int
) -> None:
    by_check, by_accept = AliveCounterCheck(), AliveCounterCheck()
    for counter in counters:
        assert by_accept.accept(counter, max_lost) == by_check.check(counter, max_lost).reject
        assert by_accept.expected == by_check.expected


@given(st.lists(alive, min_size=1, max_size=60), st.integers(0, 3))
def test_alive_counter_moves_only_on_accepted_frames_and_two_in_a_row(
    counters: list[int], max_lost: int
) -> None:
    check = AliveCounterCheck()
    expected: int | None = None  # the next counter of the accepted sequence
    rejected: int | None = None  # the counter rejected just before
    for counter in counters:
        verdict = check.check(counter, max_lost)
        assert verdict.received == counter
        if expected is None:
            assert verdict.accepted and verdict.reason == CounterStatus.FIRST
        elif counter == expected:
            assert verdict.accepted and verdict.reason == CounterStatus.OK
        elif counter != (expected - 1) % 16 and (counter - expected) % 16 <= max_lost:
            assert verdict.accepted and verdict.reason == CounterStatus.OK_SOME_LOST
        elif rejected is not None and counter == (rejected + 1) % 16:
            assert verdict.accepted and verdict.reason == CounterStatus.RESYNC
        elif counter == (expected - 1) % 16:
            assert not verdict.accepted and verdict.reason == CounterStatus.REPEATED
        else:
            assert not verdict.accepted and verdict.reason == CounterStatus.SKIPPED
            assert verdict.missing == (counter - expected) % 16
        if verdict.accepted:
            expected, rejected = (counter + 1) % 16, None
        else:
            rejected = counter
        assert check.expected == expected


def test_alive_counter_sender_wraps() -> None:
    counter = AliveCounter(14)
    assert [counter.next() for _ in range(4)] == [14, 15, 0, 1]
    with pytest.raises(ProtocolError):
        AliveCounter(16)


# --------------------------------------------------------------------------- cycle codec


@given(
    st.lists(
        st.tuples(int16, controls, positions, velocities, int16, nibbles, words),
        min_size=1,
        max_size=40,
    )
)
def test_cycle_codec_matches_frame_functions(cycles: list[tuple[int, ...]]) -> None:
    node_ids = (3, 1, 127, 4)
    master = CycleCodec(node_ids)
    drives = CycleCodec(node_ids)
    for number, (current, control, position, velocity, bridge, status, word) in enumerate(cycles):
        for index, node in enumerate(node_ids):
            command = master.encode_command(index, current, control)
            assert command == codec.encode_command(node, current, control, number % 16)
            verdict = drives.decode_command_into(index, command)
            assert verdict.accepted
            assert drives.command.current_ma[index] == current
            assert drives.command.control[index] == control

            fast = drives.encode_feedback_fast(index, position, velocity, bridge, status)
            assert fast == codec.encode_feedback_fast(
                node, position, velocity, bridge, status, number % 16
            )
            assert master.decode_feedback_fast_into(index, fast).accepted
            buffer = master.feedback_fast
            assert (
                buffer.position_counts[index],
                buffer.velocity_mrad_s[index],
                buffer.bridge_counts[index],
                buffer.status[index],
                buffer.alive[index],
            ) == (position, velocity, bridge, status, number % 16)

            slow = drives.encode_feedback_slow(index, current, word)
            assert slow == codec.encode_feedback_slow(node, current, word, number % 16)
            assert master.decode_feedback_slow_into(index, slow).accepted
            assert master.feedback_slow.statusword[index] == word


def test_cycle_codec_detects_lost_frame_and_leaves_buffer_on_error() -> None:
    master, drives = CycleCodec(), CycleCodec()
    frames = [drives.encode_feedback_fast(1, 100 * k, 0, 0, 1) for k in range(4)]
    assert master.decode_feedback_fast_into(1, frames[0]).reason == CounterStatus.FIRST
    verdict = master.decode_feedback_fast_into(1, frames[2])
    assert (verdict.reason, verdict.missing) == (CounterStatus.SKIPPED, 1)
    assert master.decode_feedback_fast_into(1, frames[3]).accepted
    assert master.decode_feedback_fast_into(1, frames[3]).reason == CounterStatus.REPEATED
    broken = bytearray(frames[0])
    broken[0] ^= 1
    with pytest.raises(ProtocolError) as info:
        master.decode_feedback_fast_into(1, broken)
    assert (info.value.frame_id, info.value.node_id) == (0x182, 2)
    assert master.feedback_fast.position_counts[1] == 300
    assert master.decode_feedback_fast_into(1, drives.encode_feedback_fast(1, 0, 0, 0, 1)).accepted


def test_cycle_codec_lookup_and_config() -> None:
    cycle = CycleCodec((1, 2, 3, 4))
    assert cycle.lookup(0x183) == (FrameKind.FEEDBACK_FAST, 2)
    assert cycle.lookup(0x201) == (FrameKind.COMMAND, 0)
    assert cycle.lookup(0x284) == (FrameKind.FEEDBACK_SLOW, 3)
    assert cycle.lookup(0x185) is None
    assert cycle.lookup(0x080) is None
    with pytest.raises(ProtocolError):
        CycleCodec((1, 1))
    with pytest.raises(ProtocolError):
        CycleCodec(())
    with pytest.raises(ProtocolError):
        CycleCodec((0,))
    cycle.encode_command(0, 0, 0)
    cycle.reset_alive()
    assert cycle.encode_command(0, 0, 0) == codec.encode_command(1, 0, 0, 0)


# --------------------------------------------------------------------------- ids


@given(nodes)
def test_classify_inverts_cob_id_functions(node: int) -> None:
    for function, kind in (
        (ids.cob_id_command, FrameKind.COMMAND),
        (ids.cob_id_feedback_fast, FrameKind.FEEDBACK_FAST),
        (ids.cob_id_feedback_slow, FrameKind.FEEDBACK_SLOW),
        (ids.cob_id_emcy, FrameKind.EMCY),
        (ids.cob_id_heartbeat, FrameKind.HEARTBEAT),
        (ids.cob_id_sdo_request, FrameKind.SDO_REQUEST),
        (ids.cob_id_sdo_response, FrameKind.SDO_RESPONSE),
    ):
        assert ids.classify(function(node)) == (kind, node)


def test_classify_fixed_and_unknown_ids() -> None:
    assert ids.classify(0x000) == (FrameKind.NMT, None)
    assert ids.classify(0x080) == (FrameKind.SYNC, None)
    assert ids.cob_id_command(1) == 0x201 and ids.cob_id_feedback_fast(4) == 0x184
    assert ids.cob_id_feedback_slow(2) == 0x282 and ids.cob_id_emcy(3) == 0x083
    assert ids.cob_id_heartbeat(4) == 0x704
    assert ids.cob_id_sdo_request(1) == 0x601 and ids.cob_id_sdo_response(1) == 0x581
    for can_id in (0x100, 0x180, 0x200, 0x381, 0x401, 0x700, 0x7E5, 0x800, -1, 0x1FFFFFFF):
        assert ids.classify(can_id) == (FrameKind.UNKNOWN, None)
    assert ids.classify("0x181") == (FrameKind.UNKNOWN, None)  # type: ignore[arg-type]
    with pytest.raises(ProtocolError):
        ids.cob_id_command(128)


# --------------------------------------------------------------------------- purity

FORBIDDEN = ("can", "cantools", "canopen", "mujoco", "zenoh", "mcap", "numpy")


def test_protocol_modules_import_only_stdlib_and_berthil() -> None:
    allowed_berthil = {"berthil.errors", "berthil.protocol"}
    for path in sorted(PROTOCOL_DIR.glob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top == "berthil":
                    assert any(name == a or name.startswith(a + ".") for a in allowed_berthil), (
                        f"{path.name} imports {name}"
                    )
                else:
                    assert top in sys.stdlib_module_names, f"{path.name} imports {name}"


def test_importing_protocol_loads_no_io_library() -> None:
    code = (
        "import sys, berthil.protocol, berthil.protocol.busload\n"
        f"bad = [m for m in {FORBIDDEN!r} if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    root = Path(__file__).resolve().parent.parent
    result = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        cwd=root,
        env={"PYTHONPATH": str(root)},
    )
    assert result.stdout.strip() == ""


def test_cycle_codec_never_writes_a_rejected_frame_into_its_buffers() -> None:
    """A repeated or skipped alive counter re-syncs but leaves the last accepted values."""
    master = CycleCodec((1,))
    fast = [codec.encode_feedback_fast(1, 100 + k, 0, 10 * k, 1, alive=k) for k in range(4)]
    slow = [codec.encode_feedback_slow(1, 50 + k, 0x0007, alive=k) for k in range(4)]
    cmd = [codec.encode_command(1, 200 + k, 9, alive=k) for k in range(4)]
    assert master.decode_feedback_fast_into(0, fast[0]).accepted
    assert master.decode_feedback_slow_into(0, slow[0]).accepted
    assert master.decode_command_into(0, cmd[0]).accepted
    # skipped (0 -> 2): rejected, buffers keep frame 0
    assert not master.decode_feedback_fast_into(0, fast[2]).accepted
    assert not master.decode_feedback_slow_into(0, slow[2]).accepted
    assert not master.decode_command_into(0, cmd[2]).accepted
    assert master.feedback_fast.position_counts[0] == 100
    assert master.feedback_slow.current_ma[0] == 50
    assert master.command.current_ma[0] == 200
    # re-synced: frame 3 follows frame 2 and is accepted
    assert master.decode_feedback_fast_into(0, fast[3]).accepted
    assert master.feedback_fast.position_counts[0] == 103
    # repeated (3 again, other content): rejected, buffer keeps 103
    again = codec.encode_feedback_fast(1, 999, 0, 0, 1, alive=3)
    assert master.decode_feedback_fast_into(0, again).reason == CounterStatus.REPEATED
    assert master.feedback_fast.position_counts[0] == 103


# --------------------------------------------------------------------------- reject reasons


def test_every_refused_frame_says_why_in_its_error() -> None:
    good = codec.encode_feedback_fast(2, 100, -5, 7, 1, 3)
    cases = {
        RejectReason.WRONG_LENGTH: good[:7],
        RejectReason.BAD_CRC: good[:-1] + bytes([good[-1] ^ 0x01]),
    }
    for reason, data in cases.items():
        with pytest.raises(ProtocolError) as info:
            codec.decode_feedback_fast(2, data)
        assert info.value.reason is reason
        with pytest.raises(ProtocolError) as info:
            CycleCodec((2,)).decode_feedback_fast_into(0, data)
        assert info.value.reason is reason
    reserved = struct.pack("<hHB", 0, 0, 0x13)
    with pytest.raises(ProtocolError) as info:
        codec.decode_feedback_slow(1, reserved + bytes([crc.e2e_crc8(0x281, reserved)]))
    assert info.value.reason is RejectReason.MALFORMED
    with pytest.raises(ProtocolError) as info:
        codec.decode_heartbeat(1, b"\x33")
    assert info.value.reason is RejectReason.MALFORMED
    with pytest.raises(ProtocolError) as info:  # an encoding error is no received frame
        codec.encode_command(1, 40000, 0, 0)
    assert info.value.reason is None


def test_a_skip_of_at_most_max_lost_frames_is_accepted_as_some_lost() -> None:
    check = AliveCounterCheck()
    check.check(3)
    verdict = check.check(6, max_lost=2)  # 4 and 5 lost, and the receiver knows it
    assert (verdict.accepted, verdict.reason, verdict.missing) == (
        True,
        CounterStatus.OK_SOME_LOST,
        2,
    )
    assert verdict.reject is None
    too_far = check.check(10, max_lost=2)  # 7, 8, 9 lost: more than known
    assert (too_far.accepted, too_far.reject) == (False, RejectReason.SKIPPED_COUNTER)
    later = check.check(10, max_lost=3)  # one cycle later the receiver knows of one more
    assert (later.reason, later.missing) == (CounterStatus.OK_SOME_LOST, 3)
    repeated = check.check(10, max_lost=15)  # a repeat is never "some lost"
    assert (repeated.accepted, repeated.reject) == (False, RejectReason.REPEATED_COUNTER)


@given(
    node=st.integers(1, 127),
    current=st.integers(-32768, 32767),
    control=st.sampled_from([0, 8, 9, 10, 12, 13]),
    alive=st.integers(0, 15),
    position=st.integers(-(1 << 17), (1 << 17) - 1),
    velocity=st.integers(-8192, 8191),
    bridge=st.integers(-32768, 32767),
)
def test_the_per_cycle_by_cob_id_paths_give_the_checked_functions_bytes(
    node: int,
    current: int,
    control: int,
    alive: int,
    position: int,
    velocity: int,
    bridge: int,
) -> None:
    rpdo1, tpdo1 = ids.COB_ID_RPDO1_BASE + node, ids.COB_ID_TPDO1_BASE + node
    command = codec.encode_command(node, current, control, alive)
    assert codec.encode_command_values(rpdo1, node, current, control, alive) == command
    assert codec.decode_command_values(rpdo1, node, command) == tuple(
        codec.decode_command(node, command)
    )
    fast = codec.encode_feedback_fast(node, position, velocity, bridge, 5, alive)
    assert (
        codec.encode_feedback_fast_values(tpdo1, node, position, velocity, bridge, 5, alive, False)
        == fast
    )
    with pytest.raises(ProtocolError):  # the CRC is still checked
        codec.decode_command_values(rpdo1, node, command[:3] + bytes([command[3] ^ 1]))


@given(
    currents=st.lists(st.integers(-32768, 32767), min_size=1, max_size=6),
    control=st.sampled_from([0, 2, 4, 6, 8, 9, 10, 11, 12, 13, 14, 15]),
    alive0=st.integers(0, 15),
)
def test_a_cycles_rpdo1s_packed_at_once_are_each_frames_independent_bytes(
    currents: list[int], control: int, alive0: int
) -> None:
    """_pack_commands (the client's cycle) gives, frame by frame, the layout and E2E CRC of
    an independent bitwise packing."""
    nodes = list(range(1, len(currents) + 1))
    cob_ids = [ids.COB_ID_RPDO1_BASE + n for n in nodes]
    alives = [(alive0 + k) % 16 for k in range(len(nodes))]
    frames = codec.encode_commands_values(cob_ids, nodes, currents, control, alives)
    assert len(frames) == len(nodes)
    for frame, cob_id, current, alive in zip(frames, cob_ids, currents, alives, strict=True):
        payload = struct.pack("<hB", current, control | (alive << 4))
        assert frame == payload + bytes((e2e_bitwise(cob_id, payload),))


@pytest.mark.parametrize(
    ("currents", "control", "alives", "named"),
    [
        ([1, 2.0, 3], 9, [0, 1, 2], "current_ma must be an integer, got float 2.0"),
        ([1, 2, 40_000], 9, [0, 1, 2], "current_ma = 40000 is outside"),
        ([1, 2, 3], 9, [0, 16, 2], "alive = 16 is outside"),
        ([1, 2, 3], 9, [0, 1, -1], "alive = -1 is outside"),
        ([-40_000, 2, 3], 9, [0, 1, 2], "current_ma = -40000 is outside"),
        ([1, 2, 3], 1, [0, 1, 2], "enable operation (bit 0) needs switch on"),
        ([1, 2, 3], 16, [0, 1, 2], "control = 16 is outside"),
    ],
)
def test_a_bad_field_in_a_cycles_rpdo1s_is_refused_naming_it_and_its_frame(
    currents: list[object], control: int, alives: list[int], named: str
) -> None:
    nodes = [1, 2, 3]
    cob_ids = [ids.COB_ID_RPDO1_BASE + n for n in nodes]
    with pytest.raises(ProtocolError, match=re.escape(named)):
        codec.encode_commands_values(cob_ids, nodes, currents, control, alives)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"shorter|longer"):  # lengths are the caller's
        codec.encode_commands_values(cob_ids, nodes, [1, 2], 9, [0, 1, 2])


@given(
    margin=st.one_of(
        st.floats(-3.0, 40.0), st.sampled_from([0.0, 2.0, 2.5, math.inf, -math.inf, math.nan])
    ),
    jump=st.integers(-40, 40),
)
def test_a_tpdo1_jump_is_implausible_exactly_when_beyond_the_margin(
    margin: float, jump: int
) -> None:
    """With no velocity the jump bound is the margin itself: the whole-count pre-check in
    front of it must let through exactly the jumps with |jump| <= margin."""
    drives, master = CycleCodec((1,)), CycleCodec((1,))
    master.set_position_plausibility([1 << 17], [margin])
    assert master.decode_feedback_fast_into(0, drives.encode_feedback_fast(0, 100, 0, 0, 1))
    frame = drives.encode_feedback_fast(0, 100 + jump, 0, 0, 1)
    if jump > margin or -jump > margin:
        with pytest.raises(ProtocolError) as info:
            master.decode_feedback_fast_into(0, frame, 0, 0.0)
        assert info.value.reason is RejectReason.IMPLAUSIBLE
    else:
        assert master.decode_feedback_fast_into(0, frame, 0, 0.0).accepted
        assert master.feedback_fast.position_counts[0] == 100 + jump
