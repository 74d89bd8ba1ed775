"""Encode and decode the BERT II drive frames: pure, table-driven, for the hot path.

Every frame of ``drivers/README.md`` has an ``encode_*`` and a ``decode_*``
function. Encoders take raw integers (counts, mA, mrad/s, bit fields) and
return ``bytes``; decoders take the data bytes (``bytes``, ``bytearray`` or
``memoryview``, e.g. ``python-can``'s ``Message.data``) and return a NamedTuple
of raw integers. Conversion to SI units is the job of the drive-parameter
module, not of this one.

Decoders check the length (DLC) exactly, the E2E CRC-8 (see
:mod:`berthil.protocol.crc`) and reserved bits, and return the alive counter;
a bad frame raises :class:`~berthil.errors.ProtocolError` with ``frame_id``
and ``node_id`` set. Whether the alive counter is acceptable is decided by an
:class:`AliveCounterCheck` kept by the receiver per COB-ID.

Encoders accept only integers (``int``, its subclasses such as ``bool`` and
``IntFlag``, and objects with ``__index__`` such as numpy integers); a
``float`` is refused even when integral, so NaN and inf cannot slip through.
Each field is checked against its bit width, and a violation raises
:class:`~berthil.errors.ProtocolError` naming the field. The drive side
saturates its measurements instead: ``saturate=True`` on the feedback
encoders, or the ``saturate_*`` helpers.

:class:`CycleCodec` is the cycle-level form: per-node COB-IDs, alive counters
and receive buffers preallocated once, addressed by node index, over the same
frame checks.

A received frame that fails a check raises :class:`~berthil.errors.ProtocolError`
whose ``reason`` is a :class:`RejectReason` (WRONG_LENGTH, BAD_CRC, MALFORMED), so a
receiver counts rejections by reason without re-deriving them; alive-counter
verdicts carry a :class:`CounterStatus` and their own ``reject`` reason.

Pure module: stdlib ``struct`` only.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Mapping, Sequence
from enum import Enum, IntEnum, IntFlag
from struct import Struct
from struct import error as StructError
from typing import Any, NamedTuple

from berthil.errors import ProtocolError
from berthil.protocol.crc import CRC8_RESIDUE, CRC8_TABLE, CRC8_XOR_OUT, e2e_seed_for_cob_id
from berthil.protocol.ids import (
    COB_ID_EMCY_BASE,
    COB_ID_HEARTBEAT_BASE,
    COB_ID_NMT,
    COB_ID_RPDO1_BASE,
    COB_ID_SYNC,
    COB_ID_TPDO1_BASE,
    COB_ID_TPDO2_BASE,
    DEFAULT_NODE_IDS,
    NODE_ID_MAX,
    NODE_ID_MIN,
    FrameKind,
    check_node_id,
)

# --------------------------------------------------------------------------- constants

DLC_SYNC: int = 0
DLC_NMT: int = 2
DLC_COMMAND: int = 4
DLC_FEEDBACK_FAST: int = 8
DLC_FEEDBACK_SLOW: int = 6
DLC_EMCY: int = 8
DLC_HEARTBEAT: int = 1

INT16_MIN: int = -0x8000
INT16_MAX: int = 0x7FFF
CURRENT_MA_MIN: int = INT16_MIN
"""Smallest current the INT16 field carries [mA]."""
CURRENT_MA_MAX: int = INT16_MAX
"""Largest current the INT16 field carries [mA]."""
CURRENT_MA_VALID: int = 3000
"""Magnitude of the valid current range of the BERT II drives [mA] (paper: ±3000 mA)."""

POSITION_BITS: int = 18
POSITION_COUNTS_MIN: int = -(1 << (POSITION_BITS - 1))
"""Smallest position the 18-bit field carries [counts] (-1 rev)."""
POSITION_COUNTS_MAX: int = (1 << (POSITION_BITS - 1)) - 1
"""Largest position the 18-bit field carries [counts] (+1 rev - 1 count)."""
POSITION_COUNTS_PER_REV: int = 1 << 17
"""Resolution of the joint-side absolute encoder [counts/rev]; ±180° is ±65536 counts."""

VELOCITY_BITS: int = 14
VELOCITY_MRAD_S_MIN: int = -(1 << (VELOCITY_BITS - 1))
"""Smallest velocity the 14-bit field carries [mrad/s]."""
VELOCITY_MRAD_S_MAX: int = (1 << (VELOCITY_BITS - 1)) - 1
"""Largest velocity the 14-bit field carries [mrad/s]."""

BRIDGE_COUNTS_MIN: int = INT16_MIN
"""Smallest strain-gauge bridge reading [ADC counts]."""
BRIDGE_COUNTS_MAX: int = INT16_MAX
"""Largest strain-gauge bridge reading [ADC counts]."""

ALIVE_MODULO: int = 16
"""The alive counter counts 0..15 and wraps."""

TPDO2_EVERY_N_SYNC_DEFAULT: int = 50
"""Default TPDO2 transmission type: one slow feedback frame every 50 SYNCs."""
HEARTBEAT_PRODUCER_TIME_MS_DEFAULT: int = 100
"""Default producer heartbeat time, object 0x1017 [ms]."""
COMMAND_WATCHDOG_MS_DEFAULT: int = 20
"""Default command (RPDO1) watchdog time, object 0x2201 [ms]."""
CURRENT_LIMIT_MA_DEFAULT: int = 3000
"""Default drive current limit, object 0x2202 [mA]."""


IntField = Any
"""A field or node id as the frame functions take it: an ``int`` (or an object with
``__index__`` where the field says so). Anything else is refused at run time with a
:class:`ProtocolError` naming the field, so the annotation leaves the value unchecked: the
compiled build (``berthil._native``) must not refuse it first with a bare ``TypeError``."""


class ControlBit(IntFlag):
    """Bits 0..3 of RPDO1 byte 2: the drive's CiA 402-like state machine commands.

    Enabling takes a sequence, never a level (``drivers/README.md``): a drive that
    powered up or was reset is SWITCH ON DISABLED and needs *shutdown* (both 0) ->
    *switch on* -> *enable operation* before it applies current.
    """

    ENABLE_OPERATION = 0x1
    """With SWITCH_ON: SWITCHED ON -> OPERATION ENABLED (apply the setpoint); 0: back to
    SWITCHED ON. A command with it set and SWITCH_ON clear is refused (malformed)."""
    QUICK_STOP = 0x2
    """1: current to zero at once; the drive goes to SWITCH ON DISABLED."""
    FAULT_RESET = 0x4
    """1: clear a latched fault (acts on the 0 -> 1 edge); the drive goes to SWITCH ON
    DISABLED."""
    SWITCH_ON = 0x8
    """1: READY TO SWITCH ON -> SWITCHED ON (power stage ready, no current); 0: shutdown,
    to READY TO SWITCH ON."""


CONTROL_SHUTDOWN: int = 0
"""Command *shutdown*: SWITCH ON DISABLED (or any enabled state) -> READY TO SWITCH ON."""
CONTROL_SWITCH_ON: int = int(ControlBit.SWITCH_ON)
"""Command *switch on*: READY TO SWITCH ON -> SWITCHED ON."""
CONTROL_ENABLE_OPERATION: int = int(ControlBit.SWITCH_ON | ControlBit.ENABLE_OPERATION)
"""Command *enable operation*: SWITCHED ON -> OPERATION ENABLED; kept while running."""
_ENABLE_WITHOUT_SWITCH_ON = 0x9
"""Mask of the two bits whose combination 0b0001 (enable, no switch on) is refused."""


class StatusBit(IntFlag):
    """Bits 48..51 of TPDO1, i.e. the low nibble of byte 6."""

    OPERATION_ENABLED = 0x1
    FAULT = 0x2
    CURRENT_LIMIT_ACTIVE = 0x4
    WATCHDOG_EXPIRED = 0x8


class Statusword(IntFlag):
    """The CiA 402 statusword bits used in TPDO2 bytes 2..3 (all other bits are 0)."""

    READY_TO_SWITCH_ON = 1 << 0
    SWITCHED_ON = 1 << 1
    OPERATION_ENABLED = 1 << 2
    FAULT = 1 << 3
    SWITCH_ON_DISABLED = 1 << 6
    """After power-on, reset, quick stop or fault reset: needs shutdown before switch on."""
    WARNING = 1 << 7
    INTERNAL_LIMIT_ACTIVE = 1 << 11
    """Current limit active."""
    WATCHDOG_EXPIRED = 1 << 14
    """Manufacturer-specific: the command watchdog expired."""


class NmtCommand(IntEnum):
    """NMT command specifiers (byte 0 of the NMT frame), CiA 301."""

    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(IntEnum):
    """NMT states carried by the heartbeat, CiA 301."""

    BOOT_UP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


class EmcyCode(IntEnum):
    """EMCY error codes (CiA 301 / CiA 402 classes) used on the BERT II bus."""

    NO_ERROR = 0x0000
    """Error reset or no error: sent when all errors are cleared."""
    CONTINUOUS_OVER_CURRENT = 0x2310
    DEVICE_HARDWARE = 0x5000
    """Strain-gauge bridge fault (open or shorted bridge, ADC out of range)."""
    CAN_OVERRUN = 0x8110
    CAN_ERROR_PASSIVE = 0x8120
    """Not produced by the emulated drive; a real CANopen stack may send it."""
    HEARTBEAT_ERROR = 0x8130
    """Heartbeat or life-guard error (consumer heartbeat, object 0x1016, timed out)."""
    RECOVERED_FROM_BUS_OFF = 0x8140
    """Not produced by the emulated drive; a real CANopen stack may send it."""
    PDO_LENGTH_ERROR = 0x8210
    """An RPDO arrived with the wrong DLC."""
    RPDO_TIMEOUT = 0x8250
    """Command watchdog (object 0x2201) expired."""


class ErrorRegister(IntFlag):
    """CiA 301 error register (object 0x1001, EMCY byte 2)."""

    GENERIC = 0x01
    CURRENT = 0x02
    VOLTAGE = 0x04
    TEMPERATURE = 0x08
    COMMUNICATION = 0x10
    DEVICE_PROFILE = 0x20
    MANUFACTURER = 0x80


EMCY_ERROR_REGISTER: Mapping[EmcyCode, int] = {
    EmcyCode.NO_ERROR: 0x00,
    EmcyCode.CONTINUOUS_OVER_CURRENT: ErrorRegister.GENERIC | ErrorRegister.CURRENT,
    EmcyCode.DEVICE_HARDWARE: ErrorRegister.GENERIC | ErrorRegister.MANUFACTURER,
    EmcyCode.CAN_OVERRUN: ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION,
    EmcyCode.CAN_ERROR_PASSIVE: ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION,
    EmcyCode.HEARTBEAT_ERROR: ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION,
    EmcyCode.RECOVERED_FROM_BUS_OFF: ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION,
    EmcyCode.PDO_LENGTH_ERROR: ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION,
    EmcyCode.RPDO_TIMEOUT: ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION,
}
"""Error register the emulated drive sends with each EMCY code."""


def emcy_name(error_code: int) -> str:
    """Name of an EMCY error code, or ``"0xXXXX"`` if it is not one of :class:`EmcyCode`."""
    try:
        return EmcyCode(error_code).name
    except ValueError:
        return f"0x{error_code:04X}"


class RejectReason(Enum):
    """Why a received frame was refused; one set for both ends of the bus.

    Decoders raise :class:`~berthil.errors.ProtocolError` with ``reason`` set to one of
    the first three; an alive-counter :class:`Verdict` names the next two; the last two
    are the receivers' own (an id nobody sends, a drive not in OPERATIONAL).
    """

    WRONG_LENGTH = "wrong_length"
    """DLC differs from the frame's layout."""
    BAD_CRC = "bad_crc"
    """E2E CRC-8 over COB-ID and data does not match."""
    MALFORMED = "malformed"
    """Reserved bits set or a value outside its code set (e.g. unknown NMT state)."""
    REPEATED_COUNTER = "repeated_counter"
    """Alive counter equal to the previous frame's: a stale or duplicated frame."""
    SKIPPED_COUNTER = "skipped_counter"
    """Alive counter jumped further than the frames the receiver knows are lost."""
    UNKNOWN_ID = "unknown_id"
    """An identifier that is no frame of this bus for this receiver (or extended / remote)."""
    NOT_OPERATIONAL = "not_operational"
    """A drive outside OPERATIONAL ignores RPDOs (CiA 301)."""
    IMPLAUSIBLE = "implausible"
    """A feedback value no real drive can report: a position outside the encoder's range,
    or a position jump larger than the velocities allow since the last accepted frame."""
    CONFLICT = "conflict"
    """A second valid frame of one sender in one cycle, different from the first: one of
    them is not the sender's (the receiver takes neither)."""


# --------------------------------------------------------------------------- layouts


class FieldLayout(NamedTuple):
    """Where a field sits in a frame, counted in the little-endian bit order of the data.

    Bit ``k`` is bit ``k % 8`` (LSB = 0) of data byte ``k // 8``; this is the
    DBC ``@1`` (Intel) start bit and the order of CANopen PDO mapping entries.
    """

    name: str
    start_bit: int
    bit_length: int
    signed: bool


class FrameLayout(NamedTuple):
    """A frame's length and its fields in order of start bit."""

    name: str
    dlc: int
    fields: tuple[FieldLayout, ...]


LAYOUT_SYNC = FrameLayout("sync", DLC_SYNC, ())
LAYOUT_NMT = FrameLayout(
    "nmt",
    DLC_NMT,
    (FieldLayout("command", 0, 8, False), FieldLayout("node_id", 8, 8, False)),
)
LAYOUT_COMMAND = FrameLayout(
    "command",
    DLC_COMMAND,
    (
        FieldLayout("current_ma", 0, 16, True),
        FieldLayout("control", 16, 4, False),
        FieldLayout("alive", 20, 4, False),
        FieldLayout("crc", 24, 8, False),
    ),
)
LAYOUT_FEEDBACK_FAST = FrameLayout(
    "feedback_fast",
    DLC_FEEDBACK_FAST,
    (
        FieldLayout("position_counts", 0, POSITION_BITS, True),
        FieldLayout("velocity_mrad_s", 18, VELOCITY_BITS, True),
        FieldLayout("bridge_counts", 32, 16, True),
        FieldLayout("status", 48, 4, False),
        FieldLayout("alive", 52, 4, False),
        FieldLayout("crc", 56, 8, False),
    ),
)
LAYOUT_FEEDBACK_SLOW = FrameLayout(
    "feedback_slow",
    DLC_FEEDBACK_SLOW,
    (
        FieldLayout("current_ma", 0, 16, True),
        FieldLayout("statusword", 16, 16, False),
        FieldLayout("alive", 32, 4, False),
        FieldLayout("reserved", 36, 4, False),
        FieldLayout("crc", 40, 8, False),
    ),
)
LAYOUT_EMCY = FrameLayout(
    "emcy",
    DLC_EMCY,
    (
        FieldLayout("error_code", 0, 16, False),
        FieldLayout("error_register", 16, 8, False),
        FieldLayout("manufacturer", 24, 40, False),
    ),
)
LAYOUT_HEARTBEAT = FrameLayout("heartbeat", DLC_HEARTBEAT, (FieldLayout("state", 0, 8, False),))

LAYOUTS: Mapping[str, FrameLayout] = {
    layout.name: layout
    for layout in (
        LAYOUT_SYNC,
        LAYOUT_NMT,
        LAYOUT_COMMAND,
        LAYOUT_FEEDBACK_FAST,
        LAYOUT_FEEDBACK_SLOW,
        LAYOUT_EMCY,
        LAYOUT_HEARTBEAT,
    )
}

# --------------------------------------------------------------------------- decoded frames


class Command(NamedTuple):
    """A decoded RPDO1 current command (raw values)."""

    current_ma: int
    """Current setpoint [mA]."""
    control: int
    """Control bits, see :class:`ControlBit`."""
    alive: int
    """Alive counter [0..15]."""

    @property
    def enable_operation(self) -> bool:
        return bool(self.control & ControlBit.ENABLE_OPERATION)

    @property
    def quick_stop(self) -> bool:
        return bool(self.control & ControlBit.QUICK_STOP)

    @property
    def fault_reset(self) -> bool:
        return bool(self.control & ControlBit.FAULT_RESET)

    @property
    def switch_on(self) -> bool:
        return bool(self.control & ControlBit.SWITCH_ON)


class FeedbackFast(NamedTuple):
    """A decoded TPDO1 fast feedback frame (raw values)."""

    position_counts: int
    """Joint position [counts], 2^17 counts/rev."""
    velocity_mrad_s: int
    """Joint velocity [mrad/s], saturated by the drive to -8192..8191."""
    bridge_counts: int
    """Strain-gauge bridge reading [ADC counts] (not a torque)."""
    status: int
    """Status bits, see :class:`StatusBit`."""
    alive: int
    """Alive counter [0..15]."""

    @property
    def operation_enabled(self) -> bool:
        return bool(self.status & StatusBit.OPERATION_ENABLED)

    @property
    def fault(self) -> bool:
        return bool(self.status & StatusBit.FAULT)

    @property
    def current_limit_active(self) -> bool:
        return bool(self.status & StatusBit.CURRENT_LIMIT_ACTIVE)

    @property
    def watchdog_expired(self) -> bool:
        return bool(self.status & StatusBit.WATCHDOG_EXPIRED)


class FeedbackSlow(NamedTuple):
    """A decoded TPDO2 slow feedback frame (raw values)."""

    current_ma: int
    """Current applied by the drive [mA]."""
    statusword: int
    """CiA 402 statusword, see :class:`Statusword`."""
    alive: int
    """Alive counter [0..15]."""


class Emergency(NamedTuple):
    """A decoded EMCY frame."""

    error_code: int
    """EMCY error code, see :class:`EmcyCode`."""
    error_register: int
    """CiA 301 error register, see :class:`ErrorRegister`."""
    manufacturer: bytes
    """The 5 manufacturer-specific bytes."""


class Heartbeat(NamedTuple):
    """A decoded heartbeat frame."""

    state: int
    """NMT state, see :class:`NmtState`."""


class NmtFrame(NamedTuple):
    """A decoded NMT command frame."""

    command: int
    """Command specifier, see :class:`NmtCommand`."""
    node_id: int
    """Addressed node, 0 = all nodes."""


# --------------------------------------------------------------------------- internals

_S_COMMAND = Struct("<hBB")  # current, control | alive << 4, crc
_S_FAST_HEAD = Struct("<IhB")  # position | velocity << 18, bridge, status | alive << 4
_S_FAST_LOW = Struct("<ih")
"""The first 6 bytes of TPDO1: position and velocity (one int32: velocity is its top 14 bits,
so an arithmetic shift sign-extends it), bridge."""
_LOW_NIBBLE: tuple[int, ...] = tuple(byte & 0xF for byte in range(256))
_HIGH_NIBBLE: tuple[int, ...] = tuple(byte >> 4 for byte in range(256))
"""A byte's low / high 4 bits (TPDO1 byte 6: status, alive counter), by table."""
_S_SLOW_HEAD = Struct("<hHB")  # current, statusword, alive
_S_EMCY = Struct("<HB5s")
_S_NMT = Struct("<BB")

_T = CRC8_TABLE
_RESIDUE = CRC8_RESIDUE
_XOR = CRC8_XOR_OUT
_SEED: tuple[int, ...] = tuple(e2e_seed_for_cob_id(cob_id) for cob_id in range(0x800))
_T_OUT: tuple[int, ...] = tuple(_T[register] ^ _XOR for register in range(256))
"""The CRC table's last step with the final XOR: the CRC byte, by one lookup."""
_BYTE: tuple[bytes, ...] = tuple(bytes((value,)) for value in range(256))
_new = tuple.__new__

_NMT_COMMANDS = frozenset(int(c) for c in NmtCommand)
_NMT_STATES = frozenset(int(s) for s in NmtState)
_HEARTBEAT_BYTES: dict[int, bytes] = {state: bytes((state,)) for state in _NMT_STATES}
_EMPTY = b""
_MANUFACTURER_ZERO = bytes(5)


def _node_error(node_id: object, frame: str) -> ProtocolError:
    return ProtocolError(
        f"{frame}: node id must be an int in {NODE_ID_MIN}..{NODE_ID_MAX}, got {node_id!r}"
    )


def _int_field(
    value: object,
    name: str,
    low: int,
    high: int,
    frame_id: int | None,
    node_id: int | None,
    saturate: bool = False,
) -> int:
    """Slow path of a field check: convert ``value`` to int, then check or clamp its range.

    Accepts ``int`` and objects with ``__index__`` (``bool``, numpy integers); refuses
    ``float`` (so NaN and inf) and anything else, naming the field.
    """
    number: int | None = None
    if not isinstance(value, float):
        try:
            number = operator.index(value)  # type: ignore[arg-type]
        except TypeError:
            number = None
    if number is None:
        raise ProtocolError(
            f"{name} must be an integer, got {type(value).__name__} {value!r}",
            frame_id=frame_id,
            node_id=node_id,
        )
    if low <= number <= high:
        return number
    if saturate:
        return low if number < low else high
    raise ProtocolError(
        f"{name} = {number} is outside {low}..{high}", frame_id=frame_id, node_id=node_id
    )


def _length_error(
    frame: str, data: object, expected: int, cob_id: int, node_id: int | None
) -> ProtocolError:
    try:
        got = str(len(data))  # type: ignore[arg-type]
    except TypeError:
        got = f"a {type(data).__name__}"
    return ProtocolError(
        f"{frame}: expected {expected} data bytes, got {got}",
        frame_id=cob_id,
        node_id=node_id,
        reason=RejectReason.WRONG_LENGTH,
    )


def _crc_error(
    frame: str, data: bytes | bytearray | memoryview, cob_id: int, node_id: int
) -> ProtocolError:
    register = _SEED[cob_id]
    for byte in data[:-1]:
        register = _T[register ^ byte]
    return ProtocolError(
        f"{frame}: CRC mismatch, received 0x{data[-1]:02X}, computed 0x{register ^ _XOR:02X}",
        frame_id=cob_id,
        node_id=node_id,
        reason=RejectReason.BAD_CRC,
    )


# The encoders' fast paths check only the ranges. Every field then goes through an
# integer-only operation (``&``, ``|``, ``<<``) or an integer struct code, so a float
# that is in range raises TypeError or struct.error there; the slow path after the
# ``except`` then names the field (and converts ``__index__`` objects, or saturates).
_ENCODE_ERRORS = (TypeError, ValueError, StructError)
_COMMAND_ERRORS = (*_ENCODE_ERRORS, IndexError)
"""(:func:`_pack_commands` also indexes the CRC table with a byte it has not checked.)"""


def _pack_command(
    cob_id: int, node_id: int, current_ma: IntField, control: IntField, alive: IntField
) -> bytes:
    """RPDO1 with COB-ID ``cob_id`` of ``node_id`` (checked by the caller once); the fields
    as :func:`encode_command` (:func:`_pack_commands` of one frame)."""
    return _pack_commands((cob_id,), (node_id,), (current_ma,), control, (alive,))[0]


def _pack_commands(
    cob_ids: Sequence[int],
    node_ids: Sequence[int],
    currents_ma: Sequence[IntField],
    control: IntField,
    alives: Sequence[IntField],
) -> list[bytes]:
    """The RPDO1s of one cycle, in order: frame k has COB-ID ``cob_ids[k]`` of
    ``node_ids[k]`` (checked by the caller once), ``currents_ma[k]``, ``control`` (every
    frame's) and ``alives[k]``; the fields as :func:`encode_command`.

    Raises:
        ProtocolError: a field of a frame is no integer or outside its range, naming it
            (the first such frame's).
    """
    try:
        if 0 <= control <= 15 and control & _ENABLE_WITHOUT_SWITCH_ON != 1:
            t = _T
            t_out = _T_OUT
            seed = _SEED
            pack = _S_COMMAND.pack
            frames: list[bytes] = []
            # (no strict=: a keyword costs a parse per call; a length mismatch ends the
            # loop early, and the slow path's strict zip raises it)
            # The rest is range checked on the way: a current outside int16 raises
            # struct.error in the pack ("h"), an alive counter outside 0..15 makes the byte
            # outside 0..255 (IndexError in the CRC table, or struct.error at "B"), a float
            # raises TypeError at the first "&" or "<<".
            for cob_id, current_ma, alive in zip(cob_ids, currents_ma, alives):  # noqa: B905
                byte2 = control | (alive << 4)
                low = seed[cob_id] ^ (current_ma & 0xFF)
                crc = t_out[t[t[low] ^ ((current_ma >> 8) & 0xFF)] ^ byte2]
                frames.append(pack(current_ma, byte2, crc))
            if len(frames) == len(cob_ids) == len(node_ids):
                return frames
    except _COMMAND_ERRORS:
        pass
    return [
        _pack_command_checked(cob_id, node_id, current_ma, control, alive)
        for cob_id, node_id, current_ma, alive in zip(
            cob_ids, node_ids, currents_ma, alives, strict=True
        )
    ]


def _pack_command_checked(
    cob_id: int, node_id: int, current_ma: object, control: object, alive: object
) -> bytes:
    """Slow path of :func:`_pack_commands`: each field converted or refused by name."""
    current = _int_field(current_ma, "current_ma", INT16_MIN, INT16_MAX, cob_id, node_id)
    bits = _int_field(control, "control", 0, 15, cob_id, node_id)
    if bits & _ENABLE_WITHOUT_SWITCH_ON == 1:
        raise ProtocolError(
            "control: enable operation (bit 0) needs switch on (bit 3)",
            frame_id=cob_id,
            node_id=node_id,
        )
    counter = _int_field(alive, "alive", 0, 15, cob_id, node_id)
    return _pack_commands((cob_id,), (node_id,), (current,), bits, (counter,))[0]


# RPDO1 decoding by table lookups (cheaper than shifts and masks per field; the control
# bits and alive counter of byte 2 by the nibble tables above):
_INT16_HIGH_BYTE: tuple[int, ...] = tuple(((b ^ 0x80) - 0x80) << 8 for b in range(256))
"""The signed value of an INT16 high byte: ``_INT16_HIGH_BYTE[b1] + b0`` is the INT16."""
_REFUSED_CONTROL_BYTES = frozenset(b for b in range(256) if b & _ENABLE_WITHOUT_SWITCH_ON == 1)
"""RPDO1 byte 2 values with enable operation set and switch on clear (refused)."""


def _unpack_command(
    cob_id: int, node_id: int, data: bytes | bytearray | memoryview
) -> tuple[int, int, int]:
    """(current_ma, control, alive) of an RPDO1 with COB-ID ``cob_id`` of ``node_id``
    (checked by the caller once); checks DLC, CRC and the control bits."""
    try:  # the length check: only 4 bytes unpack into 4 names
        b0, b1, b2, b3 = data
    except ValueError:
        raise _length_error("RPDO1 command", data, DLC_COMMAND, cob_id, node_id) from None
    t = _T
    # The CRC over the whole frame, CRC byte included, leaves a constant residue.
    if t[t[t[t[_SEED[cob_id] ^ b0] ^ b1] ^ b2] ^ b3] != _RESIDUE:
        raise _crc_error("RPDO1 command", data, cob_id, node_id)
    if b2 in _REFUSED_CONTROL_BYTES:
        raise ProtocolError(
            "RPDO1 command: enable operation (bit 16) without switch on (bit 19)",
            frame_id=cob_id,
            node_id=node_id,
            reason=RejectReason.MALFORMED,
        )
    return _INT16_HIGH_BYTE[b1] + b0, _LOW_NIBBLE[b2], _HIGH_NIBBLE[b2]


def _pack_feedback_fast(
    cob_id: int,
    node_id: int,
    position_counts: IntField,
    velocity_mrad_s: IntField,
    bridge_counts: IntField,
    status: IntField,
    alive: IntField,
    saturate: bool,
) -> bytes:
    """TPDO1 with COB-ID ``cob_id`` of ``node_id`` (checked by the caller once); the
    fields as :func:`encode_feedback_fast`."""
    try:
        # The pack checks the rest: bridge_counts outside int16 ("h"), a negative status or
        # an alive counter outside 0..15 (the last byte, "B") raise struct.error.
        if (
            POSITION_COUNTS_MIN <= position_counts <= POSITION_COUNTS_MAX
            and VELOCITY_MRAD_S_MIN <= velocity_mrad_s <= VELOCITY_MRAD_S_MAX
            and status <= 15
        ):
            head = _S_FAST_HEAD.pack(
                (position_counts & 0x3FFFF) | ((velocity_mrad_s & 0x3FFF) << 18),
                bridge_counts,
                status | (alive << 4),
            )
            t = _T
            b0, b1, b2, b3, b4, b5, b6 = head
            crc = t[t[t[t[t[t[t[_SEED[cob_id] ^ b0] ^ b1] ^ b2] ^ b3] ^ b4] ^ b5] ^ b6]
            return head + _BYTE[crc ^ 0xFF]
    except _ENCODE_ERRORS:
        pass
    return _pack_feedback_fast(
        cob_id,
        node_id,
        _int_field(
            position_counts,
            "position_counts",
            POSITION_COUNTS_MIN,
            POSITION_COUNTS_MAX,
            cob_id,
            node_id,
            saturate,
        ),
        _int_field(
            velocity_mrad_s,
            "velocity_mrad_s",
            VELOCITY_MRAD_S_MIN,
            VELOCITY_MRAD_S_MAX,
            cob_id,
            node_id,
            saturate,
        ),
        _int_field(bridge_counts, "bridge_counts", INT16_MIN, INT16_MAX, cob_id, node_id, saturate),
        _int_field(status, "status", 0, 15, cob_id, node_id),
        _int_field(alive, "alive", 0, 15, cob_id, node_id),
        saturate,
    )


def _unpack_feedback_fast(
    cob_id: int, node_id: int, data: bytes | bytearray | memoryview
) -> tuple[int, int, int, int, int]:
    try:  # the length check: only 8 bytes unpack into 8 names
        b0, b1, b2, b3, b4, b5, b6, b7 = data
    except ValueError:
        raise _length_error("TPDO1 feedback", data, DLC_FEEDBACK_FAST, cob_id, node_id) from None
    t = _T
    if t[t[t[t[t[t[t[t[_SEED[cob_id] ^ b0] ^ b1] ^ b2] ^ b3] ^ b4] ^ b5] ^ b6] ^ b7] != _RESIDUE:
        raise _crc_error("TPDO1 feedback", data, cob_id, node_id)
    low, bridge_counts = _S_FAST_LOW.unpack_from(data)
    return (
        ((low & 0x3FFFF) ^ 0x20000) - 0x20000,
        low >> 18,
        bridge_counts,
        _LOW_NIBBLE[b6],
        _HIGH_NIBBLE[b6],
    )


def _pack_feedback_slow(
    cob_id: int,
    node_id: int,
    current_ma: IntField,
    statusword: IntField,
    alive: IntField,
    saturate: bool,
) -> bytes:
    try:
        if INT16_MIN <= current_ma <= INT16_MAX and 0 <= statusword <= 0xFFFF and 0 <= alive <= 15:
            head = _S_SLOW_HEAD.pack(current_ma, statusword, alive)
            t = _T
            b0, b1, b2, b3, b4 = head
            return head + _BYTE[t[t[t[t[t[_SEED[cob_id] ^ b0] ^ b1] ^ b2] ^ b3] ^ b4] ^ 0xFF]
    except _ENCODE_ERRORS:
        pass
    return _pack_feedback_slow(
        cob_id,
        node_id,
        _int_field(current_ma, "current_ma", INT16_MIN, INT16_MAX, cob_id, node_id, saturate),
        _int_field(statusword, "statusword", 0, 0xFFFF, cob_id, node_id),
        _int_field(alive, "alive", 0, 15, cob_id, node_id),
        saturate,
    )


def _unpack_feedback_slow(
    cob_id: int, node_id: int, data: bytes | bytearray | memoryview
) -> tuple[int, int, int]:
    if len(data) != DLC_FEEDBACK_SLOW:
        raise _length_error("TPDO2 feedback", data, DLC_FEEDBACK_SLOW, cob_id, node_id)
    t = _T
    b0, b1, b2, b3, b4, b5 = data
    if t[t[t[t[t[t[_SEED[cob_id] ^ b0] ^ b1] ^ b2] ^ b3] ^ b4] ^ b5] != _RESIDUE:
        raise _crc_error("TPDO2 feedback", data, cob_id, node_id)
    if b4 & 0xF0:
        raise ProtocolError(
            "TPDO2 feedback: reserved bits 36..39 are set",
            frame_id=cob_id,
            node_id=node_id,
            reason=RejectReason.MALFORMED,
        )
    return ((b0 | (b1 << 8)) ^ 0x8000) - 0x8000, b2 | (b3 << 8), b4


# --------------------------------------------------------------------------- saturation


def saturate_current_ma(current_ma: IntField) -> int:
    """Clamp an integer current to the INT16 field [mA]."""
    return _int_field(current_ma, "current_ma", INT16_MIN, INT16_MAX, None, None, True)


def saturate_position_counts(position_counts: IntField) -> int:
    """Clamp an integer position to the signed 18-bit field [counts]."""
    return _int_field(
        position_counts,
        "position_counts",
        POSITION_COUNTS_MIN,
        POSITION_COUNTS_MAX,
        None,
        None,
        True,
    )


def saturate_velocity_mrad_s(velocity_mrad_s: IntField) -> int:
    """Clamp an integer velocity to the signed 14-bit field [mrad/s] (±8.191 rad/s)."""
    return _int_field(
        velocity_mrad_s,
        "velocity_mrad_s",
        VELOCITY_MRAD_S_MIN,
        VELOCITY_MRAD_S_MAX,
        None,
        None,
        True,
    )


def saturate_bridge_counts(bridge_counts: IntField) -> int:
    """Clamp an integer bridge reading to the INT16 field [ADC counts]."""
    return _int_field(bridge_counts, "bridge_counts", INT16_MIN, INT16_MAX, None, None, True)


# --------------------------------------------------------------------------- frame functions


def encode_sync() -> bytes:
    """SYNC (COB-ID 0x080): no data."""
    return _EMPTY


def decode_sync(data: bytes | bytearray | memoryview) -> None:
    """Check a SYNC frame: DLC 0 (this bus uses no SYNC counter)."""
    if len(data) != DLC_SYNC:
        raise _length_error("SYNC", data, DLC_SYNC, COB_ID_SYNC, None)


def encode_nmt(command: IntField, node_id: IntField = 0) -> bytes:
    """NMT command (COB-ID 0x000) for one node or, with ``node_id`` 0, for all nodes."""
    command = _int_field(command, "command", 0, 0xFF, COB_ID_NMT, None)
    if command not in _NMT_COMMANDS:
        raise ProtocolError(f"NMT: unknown command specifier 0x{command:02X}", frame_id=COB_ID_NMT)
    node_id = _int_field(node_id, "NMT node id (0 = all)", 0, NODE_ID_MAX, COB_ID_NMT, None)
    return _S_NMT.pack(command, node_id)


def decode_nmt(data: bytes | bytearray | memoryview) -> NmtFrame:
    """Decode an NMT command frame; unknown specifiers and node ids > 127 raise."""
    if len(data) != DLC_NMT:
        raise _length_error("NMT", data, DLC_NMT, COB_ID_NMT, None)
    command, node_id = _S_NMT.unpack(data)
    if command not in _NMT_COMMANDS:
        raise ProtocolError(
            f"NMT: unknown command specifier 0x{command:02X}",
            frame_id=COB_ID_NMT,
            reason=RejectReason.MALFORMED,
        )
    if node_id > NODE_ID_MAX:
        raise ProtocolError(
            f"NMT: node id {node_id} is above 127",
            frame_id=COB_ID_NMT,
            reason=RejectReason.MALFORMED,
        )
    return NmtFrame(command, node_id)


def encode_command(
    node_id: IntField, current_ma: IntField, control: IntField, alive: IntField
) -> bytes:
    """RPDO1 current command, master -> drive (COB-ID 0x200 + node, DLC 4).

    Args:
        node_id: drive node id [1..127].
        current_ma: current setpoint [mA], INT16 (the drives accept ±3000 mA).
        control: control bits [0..15], see :class:`ControlBit` (enable operation needs
            switch on).
        alive: alive counter [0..15].
    """
    if type(node_id) is not int or not NODE_ID_MIN <= node_id <= NODE_ID_MAX:
        raise _node_error(node_id, "RPDO1 command")
    return _pack_command(COB_ID_RPDO1_BASE + node_id, node_id, current_ma, control, alive)


def decode_command(node_id: IntField, data: bytes | bytearray | memoryview) -> Command:
    """Decode an RPDO1 current command (drive side); checks DLC, CRC and the control bits."""
    if type(node_id) is not int or not NODE_ID_MIN <= node_id <= NODE_ID_MAX:
        raise _node_error(node_id, "RPDO1 command")
    return _new(Command, _unpack_command(COB_ID_RPDO1_BASE + node_id, node_id, data))


def encode_feedback_fast(
    node_id: IntField,
    position_counts: IntField,
    velocity_mrad_s: IntField,
    bridge_counts: IntField,
    status: IntField,
    alive: IntField,
    *,
    saturate: bool = False,
) -> bytes:
    """TPDO1 fast feedback, drive -> master (COB-ID 0x180 + node, DLC 8).

    Args:
        node_id: drive node id [1..127].
        position_counts: joint position [counts], signed 18 bit.
        velocity_mrad_s: joint velocity [mrad/s], signed 14 bit.
        bridge_counts: strain-gauge bridge reading [ADC counts], signed 16 bit.
        status: status bits [0..15], see :class:`StatusBit`.
        alive: alive counter [0..15].
        saturate: clamp position, velocity and bridge to their fields instead of raising
            (what the drive does).
    """
    if type(node_id) is not int or not NODE_ID_MIN <= node_id <= NODE_ID_MAX:
        raise _node_error(node_id, "TPDO1 feedback")
    return _pack_feedback_fast(
        COB_ID_TPDO1_BASE + node_id,
        node_id,
        position_counts,
        velocity_mrad_s,
        bridge_counts,
        status,
        alive,
        saturate,
    )


def decode_feedback_fast(node_id: IntField, data: bytes | bytearray | memoryview) -> FeedbackFast:
    """Decode a TPDO1 fast feedback frame (master side); checks DLC and CRC."""
    if type(node_id) is not int or not NODE_ID_MIN <= node_id <= NODE_ID_MAX:
        raise _node_error(node_id, "TPDO1 feedback")
    return _new(FeedbackFast, _unpack_feedback_fast(COB_ID_TPDO1_BASE + node_id, node_id, data))


def encode_feedback_slow(
    node_id: IntField,
    current_ma: IntField,
    statusword: IntField,
    alive: IntField,
    *,
    saturate: bool = False,
) -> bytes:
    """TPDO2 slow feedback, drive -> master (COB-ID 0x280 + node, DLC 6).

    Args:
        node_id: drive node id [1..127].
        current_ma: applied current [mA], INT16.
        statusword: CiA 402 statusword [0..0xFFFF], see :class:`Statusword`.
        alive: alive counter [0..15].
        saturate: clamp the current to INT16 instead of raising.
    """
    if type(node_id) is not int or not NODE_ID_MIN <= node_id <= NODE_ID_MAX:
        raise _node_error(node_id, "TPDO2 feedback")
    return _pack_feedback_slow(
        COB_ID_TPDO2_BASE + node_id, node_id, current_ma, statusword, alive, saturate
    )


def decode_feedback_slow(node_id: IntField, data: bytes | bytearray | memoryview) -> FeedbackSlow:
    """Decode a TPDO2 slow feedback frame (master side); checks DLC, CRC and reserved bits."""
    if type(node_id) is not int or not NODE_ID_MIN <= node_id <= NODE_ID_MAX:
        raise _node_error(node_id, "TPDO2 feedback")
    return _new(FeedbackSlow, _unpack_feedback_slow(COB_ID_TPDO2_BASE + node_id, node_id, data))


# The per-cycle paths of a drive that checked its node id and COB-IDs once: the same
# functions as behind encode_feedback_fast / decode_command, without the node-id check
# and the NamedTuple of every call.
decode_command_values = _unpack_command
encode_feedback_fast_values = _pack_feedback_fast
encode_command_values = _pack_command
encode_commands_values = _pack_commands


def encode_emcy(
    node_id: IntField,
    error_code: IntField,
    error_register: IntField,
    manufacturer: object = _MANUFACTURER_ZERO,
) -> bytes:
    """EMCY, drive -> master (COB-ID 0x080 + node, DLC 8; no CRC, as CiA 301).

    Args:
        node_id: drive node id [1..127].
        error_code: EMCY error code [0..0xFFFF], see :class:`EmcyCode`.
        error_register: CiA 301 error register [0..255], see :class:`ErrorRegister`.
        manufacturer: exactly 5 manufacturer-specific bytes.
    """
    cob_id = COB_ID_EMCY_BASE + check_node_id(node_id)
    error_code = _int_field(error_code, "error_code", 0, 0xFFFF, cob_id, node_id)
    error_register = _int_field(error_register, "error_register", 0, 0xFF, cob_id, node_id)
    if not isinstance(manufacturer, (bytes, bytearray)) or len(manufacturer) != 5:
        raise ProtocolError(
            f"manufacturer must be 5 bytes, got {manufacturer!r}", frame_id=cob_id, node_id=node_id
        )
    return _S_EMCY.pack(error_code, error_register, bytes(manufacturer))


def decode_emcy(node_id: IntField, data: bytes | bytearray | memoryview) -> Emergency:
    """Decode an EMCY frame; checks the DLC (unknown codes are returned, not refused)."""
    cob_id = COB_ID_EMCY_BASE + check_node_id(node_id)
    if len(data) != DLC_EMCY:
        raise _length_error("EMCY", data, DLC_EMCY, cob_id, node_id)
    return Emergency(*_S_EMCY.unpack(data))


def encode_heartbeat(node_id: IntField, state: IntField) -> bytes:
    """Heartbeat (COB-ID 0x700 + node, DLC 1) carrying an NMT state (:class:`NmtState`)."""
    cob_id = COB_ID_HEARTBEAT_BASE + check_node_id(node_id)
    if type(state) is not int or state not in _NMT_STATES:
        state = _int_field(state, "state", 0, 0xFF, cob_id, node_id)
        if state not in _NMT_STATES:
            raise ProtocolError(
                f"heartbeat: unknown NMT state 0x{state:02X}", frame_id=cob_id, node_id=node_id
            )
    return _HEARTBEAT_BYTES[state]


def decode_heartbeat(node_id: IntField, data: bytes | bytearray | memoryview) -> Heartbeat:
    """Decode a heartbeat; checks the DLC and that the state is a CiA 301 NMT state."""
    cob_id = COB_ID_HEARTBEAT_BASE + check_node_id(node_id)
    if len(data) != DLC_HEARTBEAT:
        raise _length_error("heartbeat", data, DLC_HEARTBEAT, cob_id, node_id)
    state = data[0]
    if state not in _NMT_STATES:
        raise ProtocolError(
            f"heartbeat: unknown NMT state 0x{state:02X}",
            frame_id=cob_id,
            node_id=node_id,
            reason=RejectReason.MALFORMED,
        )
    return Heartbeat(state)


# --------------------------------------------------------------------------- alive counters


class CounterStatus(Enum):
    """What an alive-counter check found (AUTOSAR E2E profile 11 statuses, simplified)."""

    FIRST = "first"
    """The first frame after construction or reset: accepted."""
    OK = "ok"
    """The previous counter + 1: accepted."""
    OK_SOME_LOST = "ok_some_lost"
    """Skipped no more frames than the receiver allowed (``max_lost``): accepted."""
    REPEATED = "repeated"
    """Equal to the previous counter: a stale or duplicated frame, rejected."""
    SKIPPED = "skipped"
    """Any other jump: rejected."""
    RESYNC = "resync"
    """Rejected as SKIPPED or REPEATED, but the frame continues the sequence of the frame
    rejected just before it (two consecutive counters): the sender's sequence really moved
    on (a reboot, frames lost in a burst), accepted, and the expectation follows it."""


class Verdict(NamedTuple):
    """Outcome of one alive-counter check."""

    accepted: bool
    reason: CounterStatus
    received: int
    """The counter that arrived [0..15]."""
    expected: int | None
    """The counter that was expected [0..15], ``None`` for the first frame."""
    missing: int
    """Frames missing before this one, modulo 16 (0 unless skipped)."""

    @property
    def reject(self) -> RejectReason | None:
        """Why the frame is refused (``None`` when accepted)."""
        if self.accepted:
            return None
        if self.reason is CounterStatus.REPEATED:
            return RejectReason.REPEATED_COUNTER
        return RejectReason.SKIPPED_COUNTER


def _verdict(expected: int, received: int) -> Verdict:
    if received == expected:
        return Verdict(True, CounterStatus.OK, received, expected, 0)
    if received == (expected - 1) % ALIVE_MODULO:
        return Verdict(False, CounterStatus.REPEATED, received, expected, 0)
    missing = (received - expected) % ALIVE_MODULO
    return Verdict(False, CounterStatus.SKIPPED, received, expected, missing)


_VERDICTS: tuple[tuple[Verdict, ...], ...] = tuple(
    tuple(_verdict(expected, received) for received in range(ALIVE_MODULO))
    for expected in range(ALIVE_MODULO)
)
_SOME_LOST: tuple[tuple[Verdict, ...], ...] = tuple(
    tuple(
        v._replace(accepted=True, reason=CounterStatus.OK_SOME_LOST)
        if v.reason is CounterStatus.SKIPPED
        else v
        for v in row
    )
    for row in _VERDICTS
)
_RESYNCED: tuple[tuple[Verdict, ...], ...] = tuple(
    tuple(v._replace(accepted=True, reason=CounterStatus.RESYNC) for v in row) for row in _VERDICTS
)
_FIRST: tuple[Verdict, ...] = tuple(
    Verdict(True, CounterStatus.FIRST, received, None, 0) for received in range(ALIVE_MODULO)
)
_SKIPPED = CounterStatus.SKIPPED
_OK: tuple[Verdict, ...] = tuple(_VERDICTS[counter][counter] for counter in range(ALIVE_MODULO))
"""The verdict on the counter that was expected (``_judge`` gives the same)."""
NEXT_ALIVE: tuple[int, ...] = tuple((counter + 1) % ALIVE_MODULO for counter in range(ALIVE_MODULO))
"""The alive counter after each one [0..15] (both ends step theirs by this lookup)."""
_JUMP_ANY = 1 << 20
"""More counts than any two TPDO1 positions (18-bit field) are apart."""


def _whole_counts_within(margin: float) -> int:
    """The whole number ``w`` for which ``jump > margin`` exactly when ``jump > w``, for
    every integer jump between two TPDO1 positions (|jump| < :data:`_JUMP_ANY`); so also
    ``-jump > margin`` exactly when ``jump < -w``. NaN and inf: no jump is beyond them."""
    if margin != margin or margin >= _JUMP_ANY:  # NaN compares False, like a huge margin
        return _JUMP_ANY
    if margin <= -_JUMP_ANY:
        return -_JUMP_ANY
    return math.floor(margin)


def _judge(expected: int, candidate: int, received: int, max_lost: int) -> Verdict:
    """The verdict on ``received`` when ``expected`` was due (-1: nothing seen yet) and
    ``candidate`` continues the frame rejected last (-1: none). Changes nothing."""
    if expected < 0:
        return _FIRST[received]
    verdict = _VERDICTS[expected][received]
    if verdict.accepted:
        return verdict
    if verdict.reason is _SKIPPED and verdict.missing <= max_lost:
        return _SOME_LOST[expected][received]
    if received == candidate:
        return _RESYNCED[expected][received]
    return verdict


class AliveCounterCheck:
    """Receiver-side alive-counter check for one COB-ID.

    Accepts the previous counter + 1 (mod 16), and a counter that skips at most
    ``max_lost`` frames (the receiver knows that many are lost, as AUTOSAR E2E
    profile 11's "OK, some lost"). A repeated counter or any other value is
    rejected and does **not** move the expectation: a forged or stale frame cannot make
    the sender's next frame look wrong. Only a frame that continues the sequence of the
    frame rejected just before it (two consecutive counters, :attr:`CounterStatus.RESYNC`)
    moves the expectation to the new sequence, so a sender whose counter really jumped
    (a reboot, a burst of lost frames) is followed after one rejected frame. The first
    frame after construction or :meth:`reset` is always accepted.
    """

    __slots__ = ("_candidate", "_expected")

    def __init__(self) -> None:
        self._expected = -1
        self._candidate = -1

    def reset(self) -> None:
        """Forget the history: the next frame is accepted as the first."""
        self._expected = -1
        self._candidate = -1

    @property
    def expected(self) -> int | None:
        """The counter the next frame should carry, ``None`` before the first frame."""
        return None if self._expected < 0 else self._expected

    def check(self, counter: IntField, max_lost: int = 0) -> Verdict:
        """Judge a received alive counter [0..15]; an accepted one moves the expectation."""
        if type(counter) is not int or not 0 <= counter <= 15:
            raise ProtocolError(f"alive counter must be an int in 0..15, got {counter!r}")
        if counter == self._expected:  # the next counter
            self._expected = (counter + 1) & 0xF
            self._candidate = -1
            return _OK[counter]
        verdict = _judge(self._expected, self._candidate, counter, max_lost)
        if verdict.accepted:
            self._expected = (counter + 1) & 0xF
            self._candidate = -1
        else:
            self._candidate = (counter + 1) & 0xF
        return verdict

    def accept(self, counter: int, max_lost: int = 0) -> RejectReason | None:
        """:meth:`check` of a counter that is an int in 0..15 by construction (the 4 bits
        a frame decoder took out): ``None`` when accepted, else why it is refused (what
        ``check(counter, max_lost).reject`` gives). The counter that was expected, the
        frame of every cycle, costs no :class:`Verdict`."""
        if counter == self._expected:  # the next counter
            self._expected = (counter + 1) & 0xF
            self._candidate = -1
            return None
        return self.check(counter, max_lost).reject


def _count(
    expected_next: list[int], candidate: list[int], index: int, received: int, max_lost: int
) -> Verdict:
    """Judge ``received`` for node ``index``; an accepted counter moves the expectation,
    a rejected one only becomes the resync candidate (see :class:`AliveCounterCheck`)."""
    verdict = _judge(expected_next[index], candidate[index], received, max_lost)
    if verdict.accepted:
        expected_next[index] = (received + 1) & 0xF
        candidate[index] = -1
    else:
        candidate[index] = (received + 1) & 0xF
    return verdict


def _implausible(detail: str, cob_id: int, node_id: int) -> ProtocolError:
    return ProtocolError(
        f"TPDO1 feedback: {detail}",
        frame_id=cob_id,
        node_id=node_id,
        reason=RejectReason.IMPLAUSIBLE,
    )


class AliveCounter:
    """Sender-side alive counter for one COB-ID: 0, 1, ..., 15, 0, ..."""

    __slots__ = ("_next",)

    def __init__(self, start: IntField = 0) -> None:
        if type(start) is not int or not 0 <= start <= 15:
            raise ProtocolError(f"alive counter start must be an int in 0..15, got {start!r}")
        self._next = start

    def next(self) -> int:
        """Return the counter for the frame about to be sent and advance."""
        value = self._next
        self._next = (value + 1) & 0xF
        return value


# --------------------------------------------------------------------------- cycle codec


class CommandBuffer:
    """Last decoded RPDO1 command per node index (raw values), lists of length n."""

    __slots__ = ("alive", "control", "current_ma")

    def __init__(self, n: int) -> None:
        self.current_ma: list[int] = [0] * n
        self.control: list[int] = [0] * n
        self.alive: list[int] = [0] * n


class FeedbackFastBuffer:
    """Last decoded TPDO1 per node index (raw values), lists of length n."""

    __slots__ = ("alive", "bridge_counts", "position_counts", "status", "velocity_mrad_s")

    def __init__(self, n: int) -> None:
        self.position_counts: list[int] = [0] * n
        self.velocity_mrad_s: list[int] = [0] * n
        self.bridge_counts: list[int] = [0] * n
        self.status: list[int] = [0] * n
        self.alive: list[int] = [0] * n


class FeedbackSlowBuffer:
    """Last decoded TPDO2 per node index (raw values), lists of length n."""

    __slots__ = ("alive", "current_ma", "statusword")

    def __init__(self, n: int) -> None:
        self.current_ma: list[int] = [0] * n
        self.statusword: list[int] = [0] * n
        self.alive: list[int] = [0] * n


class CycleCodec:
    """Cycle-level fast path for the cyclic frames of one bus, for either end.

    Nodes are addressed by *index* into :attr:`node_ids`. Everything per node
    is built once: COB-IDs, CRC seeds, one sender alive counter per COB-ID
    (used by the ``encode_*`` methods) and one alive-counter check per COB-ID
    (used by the ``decode_*_into`` methods, same verdicts as
    :class:`AliveCounterCheck`). Decoded values go into preallocated buffers
    (:attr:`command`, :attr:`feedback_fast`, :attr:`feedback_slow`), one list
    element per node, so a whole cycle can be converted to SI with one array
    operation. The master uses the command encoder and the feedback decoders,
    the (emulated) drives the others.

    Every frame goes through the same checks as the frame functions (one code
    path: ``_pack_*`` / ``_unpack_*``). A frame that fails its length, CRC or
    reserved-bit check raises :class:`ProtocolError` (with its
    :class:`RejectReason`) and leaves the buffers and the alive-counter history
    untouched. A frame whose alive counter is rejected (repeated or skipped) is
    never written into the buffers and does not move the expectation (only a
    :attr:`CounterStatus.RESYNC` does, as in :class:`AliveCounterCheck`): the
    buffers hold the last accepted frame only.

    Feedback plausibility (master side, :meth:`set_position_plausibility` and the
    ``jump_counts_per_mrad_s`` argument of :meth:`decode_feedback_fast_into`): a TPDO1
    whose position lies outside the encoder's range, or jumped further since the last
    accepted frame than its velocities allow, raises ``ProtocolError`` with
    :attr:`RejectReason.IMPLAUSIBLE` and changes nothing.
    """

    __slots__ = (
        "_cand_command",
        "_cand_fast",
        "_cand_slow",
        "_jump_free_counts",
        "_jump_margin_counts",
        "_lookup",
        "_position_limit_counts",
        "_rx_command",
        "_rx_fast",
        "_rx_slow",
        "_tx_command",
        "_tx_fast",
        "_tx_slow",
        "cob_ids_command",
        "cob_ids_feedback_fast",
        "cob_ids_feedback_slow",
        "command",
        "feedback_fast",
        "feedback_slow",
        "node_ids",
    )

    def __init__(self, node_ids: Sequence[int] = DEFAULT_NODE_IDS) -> None:
        ids = tuple(check_node_id(node_id) for node_id in node_ids)
        if not ids:
            raise ProtocolError("CycleCodec needs at least one node id")
        if len(set(ids)) != len(ids):
            raise ProtocolError(f"node ids must be unique, got {ids}")
        n = len(ids)
        self.node_ids: tuple[int, ...] = ids
        self.cob_ids_command: tuple[int, ...] = tuple(COB_ID_RPDO1_BASE + i for i in ids)
        self.cob_ids_feedback_fast: tuple[int, ...] = tuple(COB_ID_TPDO1_BASE + i for i in ids)
        self.cob_ids_feedback_slow: tuple[int, ...] = tuple(COB_ID_TPDO2_BASE + i for i in ids)
        self.command = CommandBuffer(n)
        self.feedback_fast = FeedbackFastBuffer(n)
        self.feedback_slow = FeedbackSlowBuffer(n)
        # Next counter to send, and counter expected next (-1: nothing received yet).
        self._tx_command = [0] * n
        self._tx_fast = [0] * n
        self._tx_slow = [0] * n
        self._rx_command = [-1] * n
        self._rx_fast = [-1] * n
        self._rx_slow = [-1] * n
        # Counter that would continue the frame rejected last (-1: none): see RESYNC.
        self._cand_command = [-1] * n
        self._cand_fast = [-1] * n
        self._cand_slow = [-1] * n
        self._position_limit_counts: list[int] = [-POSITION_COUNTS_MIN] * n  # the field: no check
        self._jump_margin_counts: list[float] = [0.0] * n
        self._jump_free_counts: list[int] = [0] * n
        """The largest whole jump within each margin [counts] (:func:`_whole_counts_within`)."""
        lookup: dict[int, tuple[FrameKind, int]] = {}
        for index in range(n):
            lookup[self.cob_ids_command[index]] = (FrameKind.COMMAND, index)
            lookup[self.cob_ids_feedback_fast[index]] = (FrameKind.FEEDBACK_FAST, index)
            lookup[self.cob_ids_feedback_slow[index]] = (FrameKind.FEEDBACK_SLOW, index)
        self._lookup = lookup

    def lookup(self, can_id: int) -> tuple[FrameKind, int] | None:
        """``(kind, node index)`` of an RPDO1, TPDO1 or TPDO2 of our nodes, else ``None``."""
        return self._lookup.get(can_id)

    def reset_alive(self) -> None:
        """Restart all sender counters at 0 and forget all receive histories."""
        n = len(self.node_ids)
        self._tx_command = [0] * n
        self._tx_fast = [0] * n
        self._tx_slow = [0] * n
        self._rx_command = [-1] * n
        self._rx_fast = [-1] * n
        self._rx_slow = [-1] * n
        self._cand_command = [-1] * n
        self._cand_fast = [-1] * n
        self._cand_slow = [-1] * n

    def reset_receive(self, index: int) -> None:
        """Forget node ``index``'s receive histories: its next frames are accepted as first."""
        self._rx_command[index] = self._rx_fast[index] = self._rx_slow[index] = -1
        self._cand_command[index] = self._cand_fast[index] = self._cand_slow[index] = -1

    def set_position_plausibility(
        self, limit_counts: Sequence[int], jump_margin_counts: Sequence[float]
    ) -> None:
        """Per node index: the largest |position| a TPDO1 may carry [counts] and the margin of
        the jump check [counts] (see :meth:`decode_feedback_fast_into`)."""
        n = len(self.node_ids)
        if len(limit_counts) != n or len(jump_margin_counts) != n:
            raise ProtocolError(f"plausibility needs {n} limits and {n} margins")
        self._position_limit_counts = [int(v) for v in limit_counts]
        self._jump_margin_counts = [float(v) for v in jump_margin_counts]
        self._jump_free_counts = [_whole_counts_within(m) for m in self._jump_margin_counts]

    # master -> drive ------------------------------------------------------------------------

    def encode_command(self, index: int, current_ma: IntField, control: IntField) -> bytes:
        """RPDO1 for node ``index`` with the next alive counter (see :func:`encode_command`)."""
        alive = self._tx_command[index]
        data = _pack_command(
            self.cob_ids_command[index], self.node_ids[index], current_ma, control, alive
        )
        self._tx_command[index] = (alive + 1) & 0xF
        return data

    def decode_command_into(
        self, index: int, data: bytes | bytearray | memoryview, max_lost: int = 0
    ) -> Verdict:
        """Decode node ``index``'s RPDO1 into :attr:`command` and judge its alive counter.

        ``max_lost``: a counter skipping at most this many frames is accepted.
        """
        current_ma, control, alive = _unpack_command(
            self.cob_ids_command[index], self.node_ids[index], data
        )
        verdict = _count(self._rx_command, self._cand_command, index, alive, max_lost)
        if verdict.accepted:
            buffer = self.command
            buffer.current_ma[index] = current_ma
            buffer.control[index] = control
            buffer.alive[index] = alive
        return verdict

    # drive -> master ------------------------------------------------------------------------

    def encode_feedback_fast(
        self,
        index: int,
        position_counts: IntField,
        velocity_mrad_s: IntField,
        bridge_counts: IntField,
        status: IntField,
        *,
        saturate: bool = False,
    ) -> bytes:
        """TPDO1 for node ``index`` and the next alive counter (:func:`encode_feedback_fast`)."""
        alive = self._tx_fast[index]
        data = _pack_feedback_fast(
            self.cob_ids_feedback_fast[index],
            self.node_ids[index],
            position_counts,
            velocity_mrad_s,
            bridge_counts,
            status,
            alive,
            saturate,
        )
        self._tx_fast[index] = (alive + 1) & 0xF
        return data

    def encode_feedback_slow(
        self, index: int, current_ma: IntField, statusword: IntField, *, saturate: bool = False
    ) -> bytes:
        """TPDO2 for node ``index`` and the next alive counter (:func:`encode_feedback_slow`)."""
        alive = self._tx_slow[index]
        data = _pack_feedback_slow(
            self.cob_ids_feedback_slow[index],
            self.node_ids[index],
            current_ma,
            statusword,
            alive,
            saturate,
        )
        self._tx_slow[index] = (alive + 1) & 0xF
        return data

    def decode_feedback_fast_into(
        self,
        index: int,
        data: bytes | bytearray | memoryview,
        max_lost: int = 0,
        jump_counts_per_mrad_s: float = -1.0,
    ) -> Verdict:
        """Decode node ``index``'s TPDO1 into :attr:`feedback_fast`; judge its alive counter.

        ``max_lost``: a counter skipping at most this many frames is accepted.

        ``jump_counts_per_mrad_s`` (>= 0: check; the receiver's time since the last
        accepted frame, in counts per mrad/s of velocity): once a frame was accepted, the
        next may move the position by at most ``margin + jump_counts_per_mrad_s *
        max(|velocity|, |previous velocity|)`` counts. The position must always lie
        within the limit of :meth:`set_position_plausibility`.

        Raises:
            ProtocolError: length, CRC (and their reasons), or ``IMPLAUSIBLE``.
        """
        position, velocity, bridge, status, alive = _unpack_feedback_fast(
            self.cob_ids_feedback_fast[index], self.node_ids[index], data
        )
        limit = self._position_limit_counts[index]
        if position > limit or position < -limit:
            raise self._outside_encoder(index, position)
        rx = self._rx_fast
        expected = rx[index]
        if alive == expected:  # the next counter: what every healthy cycle brings
            verdict = _OK[alive]
        else:
            verdict = _judge(expected, self._cand_fast[index], alive, max_lost)
            if not verdict.accepted:
                self._cand_fast[index] = (alive + 1) & 0xF
                return verdict
        buffer = self.feedback_fast
        if jump_counts_per_mrad_s >= 0.0 and expected >= 0:
            jump = position - buffer.position_counts[index]
            free = self._jump_free_counts[index]
            # Within the margin the bound (margin + a product >= 0) holds whatever the
            # velocities: only a larger jump needs them (|jump| > margin, in whole counts).
            if jump > free or jump < -free:
                margin = self._jump_margin_counts[index]
                previous = buffer.velocity_mrad_s[index]
                speed = velocity if velocity >= 0 else -velocity
                if previous > speed or -previous > speed:
                    speed = previous if previous >= 0 else -previous
                bound = margin + jump_counts_per_mrad_s * speed
                if jump > bound or -jump > bound:
                    raise _implausible(
                        f"position jumped {jump} counts, more than the {bound:.0f} counts"
                        f" its velocities (<= {speed} mrad/s) and the margin allow",
                        self.cob_ids_feedback_fast[index],
                        self.node_ids[index],
                    )
        rx[index] = NEXT_ALIVE[alive]
        self._cand_fast[index] = -1
        buffer.position_counts[index] = position
        buffer.velocity_mrad_s[index] = velocity
        buffer.bridge_counts[index] = bridge
        buffer.status[index] = status
        buffer.alive[index] = alive
        return verdict

    def verify_feedback_fast(self, index: int, data: bytes | bytearray | memoryview) -> None:
        """Check node ``index``'s TPDO1 (length, CRC, encoder range) and change nothing.

        Raises:
            ProtocolError: as :meth:`decode_feedback_fast_into` (no counter, no jump check).
        """
        position = _unpack_feedback_fast(
            self.cob_ids_feedback_fast[index], self.node_ids[index], data
        )[0]
        limit = self._position_limit_counts[index]
        if position > limit or position < -limit:
            raise self._outside_encoder(index, position)

    def _outside_encoder(self, index: int, position: int) -> ProtocolError:
        return _implausible(
            f"position {position} counts is outside the encoder's"
            f" ±{self._position_limit_counts[index]}",
            self.cob_ids_feedback_fast[index],
            self.node_ids[index],
        )

    def verify_feedback_slow(self, index: int, data: bytes | bytearray | memoryview) -> None:
        """Check node ``index``'s TPDO2 (length, CRC, reserved bits) and change nothing.

        Raises:
            ProtocolError: as :meth:`decode_feedback_slow_into` (no counter check).
        """
        _unpack_feedback_slow(self.cob_ids_feedback_slow[index], self.node_ids[index], data)

    def decode_feedback_slow_into(
        self, index: int, data: bytes | bytearray | memoryview, max_lost: int = 0
    ) -> Verdict:
        """Decode node ``index``'s TPDO2 into :attr:`feedback_slow`; judge its alive counter.

        ``max_lost``: a counter skipping at most this many frames is accepted.
        """
        current_ma, statusword, alive = _unpack_feedback_slow(
            self.cob_ids_feedback_slow[index], self.node_ids[index], data
        )
        verdict = _count(self._rx_slow, self._cand_slow, index, alive, max_lost)
        if verdict.accepted:
            buffer = self.feedback_slow
            buffer.current_ma[index] = current_ma
            buffer.statusword[index] = statusword
            buffer.alive[index] = alive
        return verdict
