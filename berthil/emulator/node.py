"""The emulated arm's side of the bus: four drives, their SDO servers, physics per SYNC.

:class:`BusNode` turns received frames into drive behaviour and physics steps, and
hands every frame it sends to a ``send(cob_id, data)`` callable. It owns no bus and no
thread (:class:`~berthil.emulator.runner.EmulatedArm` adds those), so a test can drive
it frame by frame.

Time base (``time_s``, given by the runner):

* **lock-step**: simulated time. Each SYNC first runs the drives' timers and the due
  fault events at the current time, then advances the physics by exactly one control
  period with the currents latched at that moment (:meth:`ArmSimulation.step_period`),
  then every OPERATIONAL drive answers with TPDO1 (and TPDO2 every N-th SYNC) carrying
  the readings at the end of the period. Without SYNC, time stands still: heartbeats
  and the watchdog run on SYNCs only. Deterministic; as fast as the machine allows.
* **real time**: the runner calls :meth:`step_physics` once per control period by its
  clock; a SYNC is answered at once with the latest readings.

SDO: one canopen ``LocalNode`` per drive on ``emulator.eds_path`` answers SDO requests
(in PRE-OPERATIONAL and OPERATIONAL), through :class:`GuardedSdoServer`: a request that
is not 8 bytes long is ignored and counted (``malformed_frames``), as a CANopen stack
drops it; a segment request with no transfer open, a block download and an unknown
command specifier are answered with an SDO abort and counted; nothing a frame carries can
raise out of the server (canopen's own server reads the first byte, and builds its abort
frame, outside its ``try``). Live objects are read from the drive (statusword
0x6041, error register 0x1001, the PDO objects 0x2030, 0x2100-0x2106, 0x2110); writes
to 0x1017, 0x1801:02, 0x2201, 0x2202 and 0x1016:01 take effect at once (range checked
against the EDS limits, abort 0x06090031/32/30). The RPDO1 objects (0x2030,
0x2110-0x2112) are written by RPDO1 only, and every other writable object of the EDS
is fixed in the emulator: a write of its present value is accepted, any other value
is refused with abort 0x08000022 (the emulated hardware cannot change it).
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import canopen
from canopen.sdo import SdoServer
from canopen.sdo.constants import (
    REQUEST_BLOCK_DOWNLOAD,
    REQUEST_BLOCK_UPLOAD,
    REQUEST_DOWNLOAD,
    REQUEST_SEGMENT_DOWNLOAD,
    REQUEST_SEGMENT_UPLOAD,
    REQUEST_UPLOAD,
    RESPONSE_ABORTED,
)
from canopen.sdo.exceptions import SdoAbortedError

from berthil.bus.od import (
    OD_APPLIED_CURRENT_MA,
    OD_BRIDGE_COUNTS,
    OD_COMMAND_WATCHDOG_TIME_MS,
    OD_CONSUMER_HEARTBEAT,
    OD_CURRENT_LIMIT_MA,
    OD_CURRENT_SETPOINT_MA,
    OD_ERROR_REGISTER,
    OD_HEARTBEAT_PRODUCER_TIME_MS,
    OD_POSITION_COUNTS,
    OD_STATUS_BITS,
    OD_STATUSWORD,
    OD_TPDO2_TRANSMISSION_TYPE,
    OD_VELOCITY_MRAD_S,
    RPDO1_OBJECTS,
)
from berthil.bus.virtual import FLAG_ERROR, FLAG_EXTENDED, FLAG_REMOTE
from berthil.bus.virtual import Frame as BusFrame
from berthil.emulator.drive import (
    TPDO2_TRANSMISSION_TYPE_MAX,
    TPDO2_TRANSMISSION_TYPE_MIN,
    DriveSdoParams,
    EmulatedDrive,
    Frame,
    answer_sync_into,
    powers_into,
)
from berthil.emulator.errors import EmulatorError
from berthil.emulator.faults import (
    BridgeFaultAction,
    DriveFaultAction,
    FaultAction,
    FaultInjector,
    HeartbeatAction,
    PowerCycleAction,
)
from berthil.emulator.publish import TruthPublisher
from berthil.emulator.sensors import SensorReadings
from berthil.emulator.simulation import ArmSimulation
from berthil.errors import ProtocolError
from berthil.protocol.codec import DLC_NMT, NmtState, decode_nmt
from berthil.protocol.ids import (
    COB_ID_HEARTBEAT_BASE,
    COB_ID_NMT,
    COB_ID_RPDO1_BASE,
    COB_ID_SDO_REQUEST_BASE,
    COB_ID_SDO_RESPONSE_BASE,
    COB_ID_SYNC,
    NODE_ID_MAX,
)

SendFn = Callable[[int, bytes], None]

ABORT_VALUE_RANGE = 0x06090030
ABORT_VALUE_TOO_HIGH = 0x06090031
ABORT_VALUE_TOO_LOW = 0x06090032
ABORT_DEVICE_STATE = 0x08000022
ABORT_GENERAL = 0x08000000
ABORT_COMMAND_SPECIFIER = 0x05040001
"""SDO abort: client/server command specifier not valid or unknown (CiA 301)."""
DLC_SDO = 8
"""Every SDO frame carries 8 data bytes (CiA 301)."""
_SDO_INITIATE = frozenset({REQUEST_DOWNLOAD, REQUEST_UPLOAD, REQUEST_BLOCK_UPLOAD})
_SDO_SEGMENT = frozenset({REQUEST_SEGMENT_DOWNLOAD, REQUEST_SEGMENT_UPLOAD})
_S_SDO_ADDRESS = struct.Struct("<HB")
_S_SDO_ABORT = struct.Struct("<BHBL")

_SDO_STATES = (NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL)

_K_NMT = 0
_K_SYNC = 1
_K_SDO = 3
_K_HEARTBEAT = 4


class _NoTask:
    def stop(self) -> None:
        pass

    def update(self, data: bytes) -> None:
        pass


class _SdoLink(canopen.Network):
    """The canopen network of the SDO servers: never connected, sends through ``send``.

    canopen's own NMT slave never sees a frame (the drives do NMT and heartbeats
    themselves); its 0x1017 write hook asks for a periodic task, which does nothing.
    """

    def __init__(self, send: SendFn) -> None:
        super().__init__()
        self._send = send

    def send_message(self, can_id: int, data: bytes | bytearray, remote: bool = False) -> None:
        self._send(can_id, bytes(data))

    def send_periodic(self, *args: object, **kwargs: object) -> Any:
        return _NoTask()


class GuardedSdoServer(SdoServer):
    """canopen's SDO server behind the checks a drive makes first (see the module docstring).

    ``on_refused`` is called for every request ignored or aborted here; the object
    dictionary's own aborts (value range, read-only, unknown object) are canopen's.
    """

    def __init__(
        self, node: canopen.LocalNode, node_id: int, on_refused: Callable[[], None]
    ) -> None:
        super().__init__(
            COB_ID_SDO_REQUEST_BASE + node_id, COB_ID_SDO_RESPONSE_BASE + node_id, node
        )
        self._on_refused = on_refused

    def on_request(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != DLC_SDO:
            self._on_refused()  # ignored: no reply to a frame that is no SDO request
            return
        ccs = data[0] & 0xE0
        if ccs in _SDO_SEGMENT:
            if self._buffer is None:  # no transfer open: canopen would fail on None
                self._refuse(ABORT_COMMAND_SPECIFIER)
                return
        elif ccs in _SDO_INITIATE:
            self._index, self._subindex = _S_SDO_ADDRESS.unpack_from(data, 1)
        elif ccs == REQUEST_BLOCK_DOWNLOAD or ccs > 0xC0:  # not supported / no such ccs
            self._index, self._subindex = _S_SDO_ADDRESS.unpack_from(data, 1)
            self._refuse(ABORT_COMMAND_SPECIFIER)
            return
        super().on_request(can_id, data, timestamp)

    def _refuse(self, abort_code: int) -> None:
        self._on_refused()
        self.abort(abort_code)

    def abort(self, abort_code: int = ABORT_GENERAL) -> None:
        """Send an SDO abort for the transfer's object (0x0000:00 before any transfer)."""
        index = self._index if self._index is not None else 0
        subindex = self._subindex if self._subindex is not None else 0
        self.send_response(_S_SDO_ABORT.pack(RESPONSE_ABORTED, index, subindex, abort_code))


def load_drive_defaults(eds_path: Path, node_id: int) -> tuple[Any, DriveSdoParams]:
    """The EDS object dictionary of ``node_id`` and the drive parameters' defaults in it.

    Raises:
        EmulatorError: the file is missing or lacks one of the objects the drive needs.
    """
    if not eds_path.is_file():
        raise EmulatorError(f"[node {node_id}] EDS not found: {eds_path}")
    od = canopen.import_od(str(eds_path), node_id=node_id)
    values = []
    for index, sub in (
        OD_HEARTBEAT_PRODUCER_TIME_MS,
        OD_TPDO2_TRANSMISSION_TYPE,
        OD_COMMAND_WATCHDOG_TIME_MS,
        OD_CURRENT_LIMIT_MA,
        OD_CONSUMER_HEARTBEAT,
    ):
        var = od.get_variable(index, sub)
        if var is None or var.default is None:
            raise EmulatorError(
                f"[node {node_id}] {eds_path.name} has no default for 0x{index:04X}:{sub:02X}"
            )
        values.append(int(var.default))
    return od, DriveSdoParams(*values)


class BusNode:
    """The drives of one arm behind one ``send`` function (see the module docstring).

    Args:
        simulation: the physics (its joint order is the order of ``node_ids``).
        node_ids: CANopen node ids, joint order (``bus.node_ids``).
        eds_path: the drives' EDS.
        lockstep: True: SYNC advances the physics; False: :meth:`step_physics` does.
        time_s: the drives' time [s] (lock-step: the emulator's simulated time).
        send: puts one frame on the bus.
        injector: fault injection (None: none).
        truth: ground-truth publication (None: none).
        auto_operational, command_max_lost_frames: see :class:`EmulatedDrive`.

    Not thread-safe: the runner serialises every call.
    """

    def __init__(
        self,
        simulation: ArmSimulation,
        node_ids: Sequence[int],
        *,
        eds_path: Path,
        lockstep: bool,
        time_s: Callable[[], float],
        send: SendFn,
        injector: FaultInjector | None = None,
        truth: TruthPublisher | None = None,
        auto_operational: bool = False,
        command_max_lost_frames: int = 1,
    ) -> None:
        if len(node_ids) != simulation.n:
            raise EmulatorError(
                f"{len(node_ids)} node ids {list(node_ids)} for {simulation.n} emulated joints"
            )
        self.simulation = simulation
        self.node_ids = tuple(node_ids)
        self.lockstep = lockstep
        self.time_s = time_s
        self._raw_send = send
        self.injector = injector if injector is not None else FaultInjector()
        self.truth = truth if truth is not None else TruthPublisher(1.0)
        self.cycle = 0
        """SYNCs received."""
        self.frames_received = 0
        """Every frame handed to the node, of any kind (error, remote, extended included)."""
        self.frames_sent = 0
        self.unknown_frames = 0
        self.malformed_frames = 0
        self.drives: tuple[EmulatedDrive, ...]
        self._index = {n: i for i, n in enumerate(self.node_ids)}
        link = _SdoLink(self.send)
        drives: list[EmulatedDrive] = []
        self._locals: list[canopen.LocalNode] = []
        self._commanded: dict[int, EmulatedDrive] = {}
        """RPDO1 COB-ID -> its drive (the cyclic frame, looked up first)."""
        self._dispatch: dict[int, tuple[int, int]] = {COB_ID_NMT: (_K_NMT, -1)}
        self._dispatch[COB_ID_SYNC] = (_K_SYNC, -1)
        for i, node_id in enumerate(self.node_ids):
            od, defaults = load_drive_defaults(eds_path, node_id)
            drive = EmulatedDrive(
                node_id,
                defaults,
                command_max_lost_frames=command_max_lost_frames,
                auto_operational=auto_operational,
            )
            local = canopen.LocalNode(node_id, od)
            local.sdo = GuardedSdoServer(local, node_id, self._count_malformed)
            local.sdo.network = link
            local.nmt.network = link
            local.add_read_callback(self._reader(i))
            local.add_write_callback(self._writer(i))
            drives.append(drive)
            self._locals.append(local)
            self._commanded[COB_ID_RPDO1_BASE + node_id] = drive
            self._dispatch[COB_ID_SDO_REQUEST_BASE + node_id] = (_K_SDO, i)
        for producer in range(1, NODE_ID_MAX + 1):
            cob_id = COB_ID_HEARTBEAT_BASE + producer
            self._dispatch.setdefault(cob_id, (_K_HEARTBEAT, producer))
        self.drives = tuple(drives)
        n = simulation.n
        self._current_ma = [0] * n
        self._enabled = [False] * n
        self._readings = simulation.last_readings.lists
        simulation.set_current_limit_ma([float(d.params.current_limit_ma) for d in self.drives])

    # ------------------------------------------------------------------ lookups

    def drive(self, node_id: int) -> EmulatedDrive:
        """The drive with CANopen node id ``node_id``."""
        try:
            return self.drives[self._index[node_id]]
        except KeyError:
            raise EmulatorError(
                f"no emulated drive with node id {node_id}; node ids: {list(self.node_ids)}"
            ) from None

    def joint_index(self, node_id: int) -> int:
        self.drive(node_id)
        return self._index[node_id]

    @property
    def readings(self) -> SensorReadings:
        """The readings the drives report now (last physics period)."""
        return self.simulation.last_readings

    def _count_malformed(self) -> None:
        self.malformed_frames += 1

    # ------------------------------------------------------------------ sending

    def send(self, cob_id: int, data: bytes) -> None:
        """Send one drive frame through the fault injector."""
        inj = self.injector
        if inj.frame_faults_active:
            for c, d in inj.filter("tx", cob_id, data, self.time_s(), self.cycle):
                self._raw_send(c, d)
                self.frames_sent += 1
        else:
            self._raw_send(cob_id, data)
            self.frames_sent += 1

    def _send_all(self, frames: Sequence[Frame]) -> None:
        for cob_id, data in frames:
            self.send(cob_id, data)

    # ------------------------------------------------------------------ life cycle

    def power_on(self) -> None:
        """Switch every drive on: boot-up heartbeats, PRE-OPERATIONAL (or OPERATIONAL)."""
        now = self.time_s()
        for drive in self.drives:
            self._send_all(drive.power_on(now))
        self._sync_limits()

    # ------------------------------------------------------------------ receiving

    def handle(self, cob_id: int, data: bytes | bytearray, extended: bool = False) -> None:
        """One received frame (through the fault injector, then to the drives)."""
        self.frames_received += 1
        if extended:
            self.unknown_frames += 1
        elif self.injector.frame_faults_active:
            for c, d in self.injector.filter("rx", cob_id, bytes(data), self.time_s(), self.cycle):
                self._handle(c, d)
        else:
            self._handle(cob_id, data)

    def handle_frames(self, frames: Sequence[BusFrame]) -> int:
        """Every frame of ``frames`` in order, as the bus hands them over (``(timestamp,
        cob_id, data, flags)``, :data:`berthil.bus.virtual.Frame`); returns how many.

        The same as :meth:`handle` (and :meth:`handle_flagged` for a frame with flags)
        frame by frame. A lock-step cycle's RPDO1s and SYNC come as one batch, so with no
        frame fault active (nothing in a batch can switch frame faults on) the batch is
        counted once, the drives' time is read once and again only after a frame that is
        no RPDO1 (a SYNC moves lock-step time on), and the RPDO1 and SYNC dispatch of
        :meth:`_handle` is inlined: one Python call less per frame.
        """
        if self.injector.frame_faults_active:  # every frame through the injector
            for _, cob_id, data, flags in frames:
                if flags:
                    self.handle_flagged(cob_id, data, flags)
                else:
                    self.handle(cob_id, data)
            return len(frames)
        commanded = self._commanded
        time_s = self.time_s
        now = time_s()
        self.frames_received += len(frames)
        for _, cob_id, data, flags in frames:
            if flags:  # rare: handle_flagged counts it itself
                self.frames_received -= 1
                self.handle_flagged(cob_id, data, flags)
            elif (drive := commanded.get(cob_id)) is not None:  # _handle's first case
                out = drive.on_command(data, now)
                if out:
                    self._send_all(out)
                continue
            elif cob_id == COB_ID_SYNC and not data:  # _handle's SYNC case
                self._on_sync(now)
            else:
                self._handle(cob_id, data)
            now = time_s()
        return len(frames)

    def handle_flagged(self, cob_id: int, data: bytes | bytearray, flags: int) -> None:
        """A frame that is not a classic 11-bit data frame (``flags`` as
        :data:`berthil.bus.virtual.Frame`): received and unknown to the drives, error and
        remote frames are counted here, an extended id is handed on (and counted there)."""
        if flags & (FLAG_ERROR | FLAG_REMOTE):
            self.frames_received += 1
            self.unknown_frames += 1
        else:
            self.handle(cob_id, data, bool(flags & FLAG_EXTENDED))

    def _handle(self, cob_id: int, data: bytes | bytearray) -> None:
        drive = self._commanded.get(cob_id)
        if drive is not None:  # an RPDO1: the frame of every cycle
            frames = drive.on_command(data, self.time_s())
            if frames:
                self._send_all(frames)
            return
        entry = self._dispatch.get(cob_id)
        if entry is None:
            self.unknown_frames += 1
            return
        kind, i = entry
        if kind == _K_SYNC:
            if len(data):  # this bus has no SYNC counter: a SYNC with data is not acted on
                self.malformed_frames += 1
                return
            self._on_sync(self.time_s())
        elif kind == _K_NMT:
            self._on_nmt(data)
        elif kind == _K_SDO:
            if self.drives[i].nmt_state in _SDO_STATES:
                self._locals[i].sdo.on_request(cob_id, bytearray(data), 0.0)
        else:  # heartbeat of node i (a producer id)
            now = self.time_s()
            for drive in self.drives:
                if drive.params.consumed_node_id == i:
                    drive.on_heartbeat(i, now)

    def _on_nmt(self, data: bytes | bytearray) -> None:
        if len(data) != DLC_NMT:
            self.malformed_frames += 1
            return
        try:
            frame = decode_nmt(data)
        except ProtocolError:
            self.malformed_frames += 1
            return
        now = self.time_s()
        for drive in self.drives:
            if frame.node_id in (0, drive.node_id):
                self._send_all(drive.on_nmt(frame.command, now))
        self._sync_limits()

    def _on_sync(self, now_s: float) -> None:
        """A SYNC received at drive time ``now_s``: the timers, (lock-step) one physics
        period, then every OPERATIONAL drive's TPDO1 and the TPDO2s due (bus order of a
        real SYNC): :func:`~berthil.emulator.drive.answer_sync_into`, each frame sent as it
        is made."""
        self.cycle += 1
        self.service(now_s)
        if self.lockstep:
            self._step()
        if self.injector.frame_faults_active:
            answer_sync_into(self.drives, self._readings, self.send)  # send() counts
        else:
            self.frames_sent += answer_sync_into(self.drives, self._readings, self._raw_send)

    # ------------------------------------------------------------------ time

    def step_physics(self) -> None:
        """Real time: one control period: timers, then the physics (no frames answered)."""
        self.service(self.time_s())
        self._step()

    def service(self, now_s: float) -> None:
        """Everything due at ``now_s`` except physics: fault events, delayed frames, the
        drives' timers (watchdog, heartbeat), the babbler."""
        inj = self.injector
        if inj.timed_pending:  # fast path: no event, delayed frame or babbler at all
            if inj.events_pending:
                for action in inj.poll(now_s):
                    self._apply(action, now_s)
            if inj.pending_delayed:
                for direction, cob_id, data in inj.release(now_s, self.cycle):
                    if direction == "tx":
                        self._raw_send(cob_id, data)
                        self.frames_sent += 1
                    else:
                        self._handle(cob_id, data)
        for drive in self.drives:
            # fast path: tick() has nothing to do before timers_due_s (a lower bound)
            if now_s >= drive.timers_due_s:
                frames = drive.tick(now_s)
                if frames:
                    self._send_all(frames)
        if inj.timed_pending and inj.babbling:
            for cob_id, data in inj.babble_frames(now_s):
                self._raw_send(cob_id, data)
                self.frames_sent += 1

    def _step(self) -> None:
        current = self._current_ma
        enabled = self._enabled
        powers_into(self.drives, current, enabled)
        em = self.simulation
        readings = em.step_period(current, enabled)
        self._readings = readings.lists
        truth = self.truth
        if truth.has_sinks:  # fast path: no subscriber, no snapshot to consider
            truth.after_period(em.time_s, em.truth)

    def _apply(self, action: FaultAction, now_s: float) -> None:
        if isinstance(action, BridgeFaultAction):
            self.simulation.set_bridge_fault(self.joint_index(action.node_id), action.mode)
        elif isinstance(action, DriveFaultAction):
            self._send_all(self.drive(action.node_id).inject_fault(action.error_code))
        elif isinstance(action, HeartbeatAction):
            self.drive(action.node_id).heartbeat_muted = action.muted
        elif isinstance(action, PowerCycleAction):
            self._send_all(self.drive(action.node_id).power_on(now_s))
            self._sync_limits()

    def _sync_limits(self) -> None:
        """The plant's current limits follow the drives' 0x2202 (they reset on NMT reset)."""
        limits = [float(d.params.current_limit_ma) for d in self.drives]
        if limits != self.simulation.plant.current_limit_ma.tolist():
            self.simulation.set_current_limit_ma(limits)

    # ------------------------------------------------------------------ SDO object access

    def _reader(self, i: int) -> Callable[..., int | None]:
        def read(index: int, subindex: int, od: Any, **_: Any) -> int | None:
            return self._read_object(i, index, subindex)

        return read

    def _read_object(self, i: int, index: int, subindex: int) -> int | None:
        drive = self.drives[i]
        p = drive.params
        key = (index, subindex)
        if key == OD_HEARTBEAT_PRODUCER_TIME_MS:
            return p.heartbeat_producer_time_ms
        if key == OD_TPDO2_TRANSMISSION_TYPE:
            return p.tpdo2_transmission_type
        if key == OD_COMMAND_WATCHDOG_TIME_MS:
            return p.command_watchdog_time_ms
        if key == OD_CURRENT_LIMIT_MA:
            return p.current_limit_ma
        if key == OD_CONSUMER_HEARTBEAT:
            return p.consumer_heartbeat
        if key == OD_ERROR_REGISTER:
            return drive.error_register
        if key == OD_STATUSWORD:
            return drive.statusword
        if key == OD_CURRENT_SETPOINT_MA:
            return drive.setpoint_ma
        if key == OD_STATUS_BITS:
            return drive.status
        pos, vel, bridge, current, _ = self._readings
        if key == OD_POSITION_COUNTS:
            return pos[i]
        if key == OD_VELOCITY_MRAD_S:
            return vel[i]
        if key == OD_BRIDGE_COUNTS:
            return bridge[i]
        if key == OD_APPLIED_CURRENT_MA:
            return current[i] if drive.operation_enabled else 0
        return None

    def _writer(self, i: int) -> Callable[..., None]:
        def write(index: int, subindex: int, od: Any, data: bytes, **_: Any) -> None:
            self._write_object(i, index, subindex, od, data)

        return write

    def _write_object(self, i: int, index: int, subindex: int, od: Any, data: bytes) -> None:
        """Check and apply one SDO download; raising SdoAbortedError aborts it."""
        drive = self.drives[i]
        key = (index, subindex)
        if key in RPDO1_OBJECTS:
            raise SdoAbortedError(ABORT_DEVICE_STATE)
        try:
            value = od.decode_raw(data)
        except (struct.error, ValueError) as exc:
            raise SdoAbortedError(ABORT_GENERAL) from exc
        if isinstance(value, int):
            if od.min is not None and value < od.min:
                raise SdoAbortedError(ABORT_VALUE_TOO_LOW)
            if od.max is not None and value > od.max:
                raise SdoAbortedError(ABORT_VALUE_TOO_HIGH)
        now = self.time_s()
        if key == OD_HEARTBEAT_PRODUCER_TIME_MS:
            drive.set_heartbeat_producer_time_ms(int(value), now)
        elif key == OD_TPDO2_TRANSMISSION_TYPE:
            if not TPDO2_TRANSMISSION_TYPE_MIN <= int(value) <= TPDO2_TRANSMISSION_TYPE_MAX:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            drive.set_tpdo2_transmission_type(int(value))
        elif key == OD_COMMAND_WATCHDOG_TIME_MS:
            drive.set_command_watchdog_time_ms(int(value), now)
        elif key == OD_CURRENT_LIMIT_MA:
            drive.set_current_limit_ma(int(value))
            self._sync_limits()
        elif key == OD_CONSUMER_HEARTBEAT:
            try:
                drive.set_consumer_heartbeat(int(value))
            except ProtocolError as exc:
                raise SdoAbortedError(ABORT_VALUE_RANGE) from exc
        else:
            present = self._locals[i].get_data(index, subindex)
            if bytes(present) != bytes(data):
                raise SdoAbortedError(ABORT_DEVICE_STATE)


__all__ = ["BusNode", "GuardedSdoServer", "load_drive_defaults"]
