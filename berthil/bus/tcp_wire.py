"""The byte format of the berthil TCP bus: the handshake and one record per CAN frame.

Pure (``struct`` only): the bus (:mod:`berthil.bus.tcp`) and the hub
(:mod:`berthil.bus.tcp_hub`) share it. A connection is a byte stream:

* the peer opens with a hello, ``b"BTCP"``, the version byte, ``receive_own``
  (0 or 1: the hub echoes the peer's own frames back to it, marked
  :data:`FLAG_ECHO`), the name length and the name (UTF-8, at most 255 bytes, for
  the hub's log);
* the hub answers ``b"BTCP"``, the version byte and a status byte (0 = accepted);
  a refused peer gets a :data:`FLAG_CONTROL` record with the reason, then the hub
  closes;
* then both directions carry records: ``flags`` (1 byte), DLC (1 byte: the data
  length in bytes, 0..64), arbitration id (4 bytes, little-endian), the data (DLC
  bytes; none for a remote frame, whose DLC is only the length it asks for; a
  control record: a UTF-8 reason of DLC bytes, up to 255). The hub forwards every frame record
  to every other peer unchanged, in the order it read them; before it closes a
  connection on purpose it sends one control record saying why.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import NamedTuple

MAGIC = b"BTCP"
VERSION = 1
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 47230
"""TCP port of the hub when the channel names none (``config/hardware/tcp_loopback.yaml``)."""

FLAG_EXTENDED = 0x01
FLAG_REMOTE = 0x02
FLAG_ERROR = 0x04
FLAG_FD = 0x08
FLAG_BRS = 0x10
FLAG_ESI = 0x20
FLAG_ECHO = 0x40
"""Set by the hub on the copy of a peer's own frame it echoes back (``receive_own``)."""
FLAG_CONTROL = 0x80
"""Not a CAN frame: a message from the hub (its data is the reason it closes the link)."""

HEADER = struct.Struct("<BBI")
"""flags, data length [bytes], arbitration id."""
HEADER_SIZE = HEADER.size
MAX_DATA = 64
"""Longest CAN (FD) payload [bytes]."""
MAX_REASON = 255
"""Longest control-record text [bytes]."""
HELLO_REPLY_SIZE = len(MAGIC) + 2
STATUS_OK = 0
STATUS_REFUSED = 1


class WireError(ValueError):
    """Bytes on a berthil TCP bus connection that do not follow the format above."""


@dataclass(frozen=True, slots=True)
class Address:
    """A hub's TCP address; ``str()`` gives ``host:port`` (IPv6 in brackets)."""

    host: str
    port: int

    def __str__(self) -> str:
        return f"[{self.host}]:{self.port}" if ":" in self.host else f"{self.host}:{self.port}"


def parse_address(channel: object, *, allow_any_port: bool = False) -> Address:
    """The hub address a bus channel names (``allow_any_port``: port 0 = any free port, to listen).

    Accepts ``"host:port"``, ``"[v6-host]:port"``, ``"tcp://host:port"``, ``":port"``,
    ``"port"`` or an int port (host 127.0.0.1), ``"host"`` (port 47230) and ``None``
    or ``""`` (127.0.0.1:47230).

    Raises:
        WireError: not an address, or the port is outside 1..65535.
    """
    if channel is None:
        return Address(DEFAULT_HOST, DEFAULT_PORT)
    text = str(channel).strip()
    if text.startswith("tcp://"):
        text = text[len("tcp://") :]
    if not text:
        return Address(DEFAULT_HOST, DEFAULT_PORT)
    host, port_text = DEFAULT_HOST, ""
    if text.startswith("["):
        end = text.find("]")
        if end < 0 or (len(text) > end + 1 and text[end + 1] != ":"):
            raise WireError(f"channel {channel!r}: expected [IPv6-host]:port")
        host, port_text = text[1:end], text[end + 2 :]
    elif text.count(":") == 1:
        host_part, port_text = text.split(":")
        host = host_part or DEFAULT_HOST
    elif ":" in text:
        raise WireError(f"channel {channel!r}: write an IPv6 host in brackets, [::1]:port")
    elif text.isdigit():
        port_text = text
    else:
        host = text
    if not port_text:
        return Address(host, DEFAULT_PORT)
    lowest = 0 if allow_any_port else 1
    if not port_text.isdigit() or not lowest <= int(port_text) <= 65535:
        raise WireError(f"channel {channel!r}: port must be an integer in {lowest}..65535")
    return Address(host, int(port_text))


def encode_hello(name: str, *, receive_own: bool) -> bytes:
    """The peer's opening bytes (the name is cut to 255 bytes of UTF-8)."""
    raw = name.encode("utf-8", "replace")[:MAX_REASON]
    return MAGIC + bytes((VERSION, int(receive_own), len(raw))) + raw


class Hello(NamedTuple):
    version: int
    receive_own: bool
    name: str


def decode_hello(buf: bytes | bytearray) -> tuple[Hello, int] | None:
    """A peer's hello from the start of ``buf`` and its length, or None if incomplete.

    Raises:
        WireError: ``buf`` does not start with the magic bytes.
    """
    fixed = len(MAGIC) + 3
    if len(buf) < len(MAGIC):
        if bytes(buf) != MAGIC[: len(buf)]:
            raise WireError(f"not a berthil TCP bus peer: opened with {bytes(buf)!r}")
        return None
    if bytes(buf[: len(MAGIC)]) != MAGIC:
        raise WireError(f"not a berthil TCP bus peer: opened with {bytes(buf[:16])!r}")
    if len(buf) < fixed:
        return None
    version, receive_own, n = buf[len(MAGIC)], buf[len(MAGIC) + 1], buf[len(MAGIC) + 2]
    if len(buf) < fixed + n:
        return None
    name = bytes(buf[fixed : fixed + n]).decode("utf-8", "replace")
    return Hello(version, bool(receive_own), name), fixed + n


def encode_hello_reply(status: int) -> bytes:
    return MAGIC + bytes((VERSION, status))


def decode_hello_reply(buf: bytes | bytearray) -> tuple[int, int]:
    """``(version, status)`` of the hub's answer (exactly :data:`HELLO_REPLY_SIZE` bytes).

    Raises:
        WireError: not a hub's answer.
    """
    if len(buf) != HELLO_REPLY_SIZE or bytes(buf[: len(MAGIC)]) != MAGIC:
        raise WireError(f"not a berthil TCP bus hub: answered {bytes(buf[:16])!r}")
    return buf[len(MAGIC)], buf[len(MAGIC) + 1]


_pack_header = HEADER.pack
_unpack_header = HEADER.unpack_from


def encode_frame(flags: int, arbitration_id: int, data: bytes | bytearray, dlc: int) -> bytes:
    """One frame record (``dlc`` = ``len(data)``, except for a remote frame: no data).

    Raises:
        WireError: a DLC above 64, data that does not match it, or an id that does
            not fit 29 bits.
    """
    if not 0 <= arbitration_id <= 0x1FFFFFFF:
        raise WireError(f"arbitration id 0x{arbitration_id:X} does not fit 29 bits")
    if not 0 <= dlc <= MAX_DATA:
        raise WireError(f"frame 0x{arbitration_id:X}: DLC {dlc}, at most {MAX_DATA}")
    flags &= ~(FLAG_CONTROL | FLAG_ECHO) & 0xFF
    if flags & FLAG_REMOTE:
        return _pack_header(flags, dlc, arbitration_id)
    if len(data) != dlc:
        raise WireError(f"frame 0x{arbitration_id:X}: DLC {dlc} but {len(data)} data bytes")
    return _pack_header(flags, dlc, arbitration_id) + data


def encode_control(reason: str) -> bytes:
    """A control record carrying ``reason`` (cut to 255 bytes of UTF-8)."""
    raw = reason.encode("utf-8", "replace")[:MAX_REASON]
    return _pack_header(FLAG_CONTROL, len(raw), 0) + raw


def _payload_size(flags: int, dlc: int, off: int) -> int:
    if flags & FLAG_CONTROL:
        return dlc
    if dlc > MAX_DATA:
        raise WireError(f"record at byte {off}: DLC {dlc}, at most {MAX_DATA}")
    return 0 if flags & FLAG_REMOTE else dlc


def complete_length(buf: bytes | bytearray | memoryview, *, allow_control: bool = True) -> int:
    """How many bytes at the start of ``buf`` are whole records (what the hub may forward).

    Raises:
        WireError: a DLC above 64, or a control record where ``allow_control`` is false
            (a peer may not send one).
    """
    end = len(buf)
    off = 0
    while off + HEADER_SIZE <= end:
        flags = buf[off]
        if flags & FLAG_CONTROL and not allow_control:
            raise WireError(f"record at byte {off}: a control record from a peer")
        nxt = off + HEADER_SIZE + _payload_size(flags, buf[off + 1], off)
        if nxt > end:
            break
        off = nxt
    return off


def record_boundary(buf: bytes | bytearray, pos: int) -> int:
    """The first record boundary at or after ``pos`` in ``buf`` (whole records from byte 0)."""
    off = 0
    while off < pos:
        off += HEADER_SIZE + _payload_size(buf[off], buf[off + 1], off)
    return off


def mark_echo(chunk: bytes) -> bytes:
    """``chunk`` (whole frame records) with :data:`FLAG_ECHO` set on every record."""
    out = bytearray(chunk)
    off, end = 0, len(out)
    while off < end:
        flags = out[off]
        out[off] = flags | FLAG_ECHO
        off += HEADER_SIZE + _payload_size(flags, out[off + 1], off)
    return bytes(out)


class Record(NamedTuple):
    flags: int
    dlc: int
    arbitration_id: int
    data: bytes


def decode_records(buf: bytes | bytearray | memoryview) -> tuple[list[Record], int]:
    """The whole records at the start of ``buf`` and the number of bytes they use.

    Raises:
        WireError: a frame record with a DLC above 64.
    """
    out: list[Record] = []
    end = len(buf)
    off = 0
    while off + HEADER_SIZE <= end:
        flags, dlc, arbitration_id = _unpack_header(buf, off)
        nxt = off + HEADER_SIZE + _payload_size(flags, dlc, off)
        if nxt > end:
            break
        out.append(Record(flags, dlc, arbitration_id, bytes(buf[off + HEADER_SIZE : nxt])))
        off = nxt
    return out, off
