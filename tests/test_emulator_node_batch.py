"""The device side's batch path (``BusNode.handle_frames``) against the general one.

A lock-step cycle's frames reach the drives as one batch, handled with the fast path of
``handle_frames`` (counted once, the drives' time read once per stretch of RPDO1s); the
same frames handed over one by one through ``handle`` / ``handle_flagged`` must leave
everything identical: frames sent, counters, drive state, physics.
"""

from __future__ import annotations

from berthil.bus.virtual import FLAG_ERROR, FLAG_EXTENDED, FLAG_FD, FLAG_REMOTE
from berthil.bus.virtual import Frame as BusFrame
from berthil.config import load_config
from berthil.emulator.drive import EmulatedDrive
from berthil.emulator.faults import FaultInjector
from berthil.emulator.node import BusNode
from berthil.emulator.simulation import ArmSimulation
from berthil.paths import resolve
from berthil.protocol.codec import (
    CONTROL_ENABLE_OPERATION,
    CONTROL_SHUTDOWN,
    CONTROL_SWITCH_ON,
    NmtCommand,
    encode_command,
    encode_nmt,
)
from berthil.protocol.ids import COB_ID_NMT, COB_ID_RPDO1_BASE, COB_ID_SYNC

Sent = list[tuple[int, bytes]]


def make_node(sent: Sent, injector: FaultInjector | None) -> BusNode:
    cfg = load_config(overrides=["emulator.seed=3"])
    sim = ArmSimulation.from_config(cfg)
    node = BusNode(
        sim,
        cfg.bus.node_ids,
        eds_path=resolve(cfg.emulator.eds_path),
        lockstep=True,
        time_s=lambda: sim.time_s,
        send=lambda cob_id, data: sent.append((cob_id, data)),
        injector=injector,
    )
    node.power_on()
    return node


def batches(node_ids: tuple[int, ...]) -> list[list[BusFrame]]:
    """NMT start, the enable sequence, then cycles of commands and SYNCs; some batches
    hold two cycles (RPDO1s after a SYNC see the time that SYNC moved on), some carry
    frames with flags, an NMT in the middle and a malformed SYNC."""
    alive = dict.fromkeys(node_ids, 0)

    def commands(current_ma: int, control: int) -> list[BusFrame]:
        out: list[BusFrame] = []
        for n in node_ids:
            data = encode_command(n, current_ma * n, control, alive[n])
            alive[n] = (alive[n] + 1) & 0xF
            out.append((0.0, COB_ID_RPDO1_BASE + n, data, 0))
        return out

    sync: BusFrame = (0.0, COB_ID_SYNC, b"", 0)
    out = [[(0.0, COB_ID_NMT, encode_nmt(NmtCommand.START), 0)]]
    for control in (CONTROL_SHUTDOWN, CONTROL_SWITCH_ON):
        out.append([*commands(0, control), sync])
    for k in range(40):
        batch = [*commands(100 + 10 * k, CONTROL_ENABLE_OPERATION), sync]
        if k % 3 == 0:  # two cycles in one batch
            batch += [*commands(-50 * k, CONTROL_ENABLE_OPERATION), sync]
        if k == 7:
            batch.insert(2, (0.0, COB_ID_RPDO1_BASE + node_ids[0], b"\x01", FLAG_EXTENDED))
            batch.insert(1, (0.0, 0x77, b"", FLAG_REMOTE))
            batch.insert(0, (0.0, 0, b"", FLAG_ERROR))
        if k == 11:
            batch.insert(3, (0.0, COB_ID_SYNC, b"\x05", 0))  # malformed: a SYNC counter
            batch.insert(1, (0.0, COB_ID_SYNC, b"", FLAG_FD))  # handled as a SYNC
        if k == 20:
            batch.insert(2, (0.0, COB_ID_NMT, encode_nmt(NmtCommand.STOP, node_ids[1]), 0))
        if k == 25:
            batch.insert(0, (0.0, COB_ID_NMT, encode_nmt(NmtCommand.START, node_ids[1]), 0))
        out.append(batch)
    return out


def drive_state(drive: EmulatedDrive) -> dict[str, object]:
    # (a class compiled by mypyc lists its attributes in __mypyc_attrs__, not __slots__)
    names = getattr(EmulatedDrive, "__slots__", None) or EmulatedDrive.__mypyc_attrs__  # type: ignore[attr-defined]
    state = {name: getattr(drive, name) for name in names if not name.startswith("__")}
    state["stats"] = repr(drive.stats)
    state["params"] = repr(drive.params)
    state["_command_check"] = drive._command_check.expected
    return state


def node_state(node: BusNode) -> tuple[object, ...]:
    return (
        node.cycle,
        node.frames_received,
        node.frames_sent,
        node.unknown_frames,
        node.malformed_frames,
        node.simulation.time_s,
        node.readings.lists,
        [drive_state(d) for d in node.drives],
    )


def run_both(faulty: bool) -> tuple[tuple[Sent, tuple[object, ...]], ...]:
    results = []
    for batched in (True, False):
        sent: Sent = []
        injector = FaultInjector(seed=11)
        if faulty:  # frames lost and doubled on the way in
            injector.drop(["rpdo1"], rate=0.2, start_s=0.01)
            injector.duplicate(["sync"], rate=0.1, start_s=0.02)
        node = make_node(sent, injector)
        for batch in batches(node.node_ids):
            if batched:
                assert node.handle_frames(batch) == len(batch)
            else:
                for _, cob_id, data, flags in batch:
                    if flags:
                        node.handle_flagged(cob_id, data, flags)
                    else:
                        node.handle(cob_id, data)
        results.append((sent, node_state(node)))
    return tuple(results)


def test_a_batch_is_handled_as_its_frames_one_by_one() -> None:
    batched, one_by_one = run_both(faulty=False)
    sent, (cycles, *_) = batched
    assert cycles > 50 and len(sent) > 4 * 50  # the cycles ran and were answered
    assert batched == one_by_one


def test_a_batch_is_handled_as_its_frames_one_by_one_with_frame_faults() -> None:
    batched, one_by_one = run_both(faulty=True)
    assert batched == one_by_one


def test_every_kind_of_frame_counts_as_received_and_the_unknown_kinds_as_unknown() -> None:
    sent: Sent = []
    node = make_node(sent, None)
    received, unknown, answered = node.frames_received, node.unknown_frames, len(sent)
    node.handle_flagged(0x7FF, b"", FLAG_ERROR)
    node.handle_flagged(COB_ID_SYNC, b"", FLAG_REMOTE)
    node.handle_flagged(0x1234567, b"\x01", FLAG_EXTENDED)
    node.handle_frames([(0.0, 0x7FF, b"", FLAG_ERROR), (0.0, 0x123, b"", FLAG_REMOTE)])
    assert node.frames_received - received == 5
    assert node.unknown_frames - unknown == 5
    assert len(sent) == answered  # nothing answers them
