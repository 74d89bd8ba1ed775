"""The byte format of the berthil-tcp bus: records round-trip, streams split anywhere, addresses."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from berthil.bus.tcp_wire import (
    FLAG_CONTROL,
    FLAG_ECHO,
    FLAG_EXTENDED,
    FLAG_FD,
    FLAG_REMOTE,
    HEADER_SIZE,
    Address,
    WireError,
    complete_length,
    decode_hello,
    decode_hello_reply,
    decode_records,
    encode_control,
    encode_frame,
    encode_hello,
    encode_hello_reply,
    mark_echo,
    parse_address,
)

frames = st.tuples(
    st.integers(0, 0x3F),  # the CAN flags (no echo, no control)
    st.integers(0, 0x1FFFFFFF),
    st.binary(max_size=64),
    st.integers(0, 64),  # the DLC of a remote frame
)


def encode(flags: int, arbitration_id: int, data: bytes, rtr_dlc: int) -> bytes:
    if flags & FLAG_REMOTE:
        return encode_frame(flags, arbitration_id, b"", rtr_dlc)
    return encode_frame(flags, arbitration_id, data, len(data))


@given(st.lists(frames, max_size=20), st.data())
def test_records_round_trip_whatever_the_stream_is_cut_into(
    items: list[tuple[int, int, bytes, int]], data: st.DataObject
) -> None:
    stream = b"".join(encode(*item) for item in items)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=5)))
    buf = bytearray()
    got = []
    for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True):
        buf += stream[a:b]
        assert complete_length(buf) <= len(buf)
        records, used = decode_records(buf)
        assert used == complete_length(buf)  # what the hub forwards is what a peer decodes
        del buf[:used]
        got += records
    assert not buf
    assert len(got) == len(items)
    for rec, (flags, arbitration_id, payload, rtr_dlc) in zip(got, items, strict=True):
        assert (rec.flags, rec.arbitration_id) == (flags, arbitration_id)
        if flags & FLAG_REMOTE:
            assert (rec.dlc, rec.data) == (rtr_dlc, b"")  # a remote frame: a DLC, no data
        else:
            assert (rec.dlc, rec.data) == (len(payload), payload)


def test_an_fd_frame_of_64_bytes_and_a_29_bit_id_survive() -> None:
    rec = encode_frame(FLAG_FD | FLAG_EXTENDED, 0x1ABCDEF0, bytes(range(64)), 64)
    assert len(rec) == HEADER_SIZE + 64
    (got,), used = decode_records(rec)
    assert used == len(rec)
    assert got.data == bytes(range(64))
    assert got.arbitration_id == 0x1ABCDEF0


@pytest.mark.parametrize(
    ("flags", "arbitration_id", "data", "dlc", "match"),
    [
        (0, 0x2000_0000, b"", 0, "29 bits"),
        (FLAG_FD, 0x100, bytes(65), 65, "at most 64"),
        (0, 0x100, b"\x01\x02", 3, "DLC 3 but 2 data bytes"),
    ],
)
def test_frames_that_cannot_be_encoded_are_refused(
    flags: int, arbitration_id: int, data: bytes, dlc: int, match: str
) -> None:
    with pytest.raises(WireError, match=match):
        encode_frame(flags, arbitration_id, data, dlc)


def test_a_sender_cannot_forge_the_hubs_flags() -> None:
    (rec,), _ = decode_records(encode_frame(FLAG_CONTROL | FLAG_ECHO | 1, 0x123, b"x", 1))
    assert rec.flags == FLAG_EXTENDED


def test_a_control_record_from_a_peer_is_refused_by_the_hub_and_read_by_a_peer() -> None:
    stream = encode_frame(0, 0x80, b"", 0) + encode_control("the hub shut down")
    with pytest.raises(WireError, match="control record from a peer"):
        complete_length(stream, allow_control=False)
    records, used = decode_records(stream)
    assert used == len(stream)
    assert records[1].flags == FLAG_CONTROL
    assert records[1].data == b"the hub shut down"


def test_a_dlc_above_64_is_a_stream_out_of_step() -> None:
    bad = bytes([0, 65, 0, 0, 0, 0]) + bytes(65)
    with pytest.raises(WireError, match="DLC 65"):
        decode_records(bad)
    with pytest.raises(WireError, match="DLC 65"):
        complete_length(bad)


def test_echo_marks_every_record_and_changes_nothing_else() -> None:
    chunk = encode_frame(0, 0x181, b"12345678", 8) + encode_frame(FLAG_REMOTE, 0x700, b"", 1)
    records, _ = decode_records(mark_echo(chunk))
    assert [r.flags for r in records] == [FLAG_ECHO, FLAG_REMOTE | FLAG_ECHO]
    assert [(r.arbitration_id, r.dlc, r.data) for r in records] == [
        (0x181, 8, b"12345678"),
        (0x700, 1, b""),
    ]


def test_hello_and_reply() -> None:
    hello = encode_hello("pid 7 berthil emulate", receive_own=True)
    assert decode_hello(hello[:5]) is None  # incomplete
    got = decode_hello(hello + b"rest")
    assert got is not None
    (version, receive_own, name), used = got
    assert (version, receive_own, name, used) == (1, True, "pid 7 berthil emulate", len(hello))
    with pytest.raises(WireError, match="not a berthil TCP bus peer"):
        decode_hello(b"GET / HTTP/1.1\r\n")
    with pytest.raises(WireError, match="not a berthil TCP bus peer"):
        decode_hello(b"GE")
    assert decode_hello_reply(encode_hello_reply(0)) == (1, 0)
    with pytest.raises(WireError, match="not a berthil TCP bus hub"):
        decode_hello_reply(b"HTTP/1")


@pytest.mark.parametrize(
    ("channel", "address"),
    [
        (None, Address("127.0.0.1", 47230)),
        ("", Address("127.0.0.1", 47230)),
        ("127.0.0.1:5000", Address("127.0.0.1", 5000)),
        ("tcp://127.0.0.1:5001", Address("127.0.0.1", 5001)),
        (":5002", Address("127.0.0.1", 5002)),
        ("5003", Address("127.0.0.1", 5003)),
        (5004, Address("127.0.0.1", 5004)),
        ("localhost", Address("localhost", 47230)),
        ("[::1]:5005", Address("::1", 5005)),
    ],
)
def test_channels_name_a_hub_address(channel: object, address: Address) -> None:
    assert parse_address(channel) == address


@pytest.mark.parametrize("channel", ["127.0.0.1:0", "127.0.0.1:70000", "h:x", "::1:5", "[::1"])
def test_bad_channels_are_refused_with_the_channel_named(channel: str) -> None:
    with pytest.raises(WireError, match="channel"):
        parse_address(channel)


def test_addresses_print_as_host_port() -> None:
    assert str(Address("127.0.0.1", 47230)) == "127.0.0.1:47230"
    assert str(Address("::1", 5)) == "[::1]:5"
    assert parse_address("127.0.0.1:0", allow_any_port=True).port == 0
