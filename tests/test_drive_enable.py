"""Enabling takes a transition, a silently reset drive is noticed and stays off, TPDO2 that
stop coming are a fault (issue 8 gap 3)."""

from __future__ import annotations

import uuid

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from berthil.config import BerthilConfig, load_config
from berthil.driver import DriveFault, DriverState, FaultReason
from berthil.emulator.drive import DriveSdoParams, EmulatedDrive, PowerState
from berthil.protocol.codec import NmtCommand, encode_command
from berthil.session import LockstepSession

P = PowerState
NODE = 3


def config(*overrides: str) -> BerthilConfig:
    return load_config(overrides=[f"bus.channel=en{uuid.uuid4().hex[:12]}", *overrides])


def model_step(state: PowerState, control: int, reset_edge: bool) -> PowerState:
    """drivers/README.md's table: what one valid command does to the power state."""
    if reset_edge or control & 0x2:  # fault reset (rising edge), quick stop
        return P.SWITCH_ON_DISABLED
    if not control & 0x8:
        return P.READY_TO_SWITCH_ON  # shutdown
    if not control & 0x1:  # switch on
        return state if state is P.SWITCH_ON_DISABLED else P.SWITCHED_ON
    if state in (P.SWITCHED_ON, P.OPERATION_ENABLED):  # enable operation
        return P.OPERATION_ENABLED
    return state


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from([0x0, 0x2, 0x4, 0x8, 0x9, 0xA, 0xB]), max_size=30))
def test_the_power_state_follows_the_cia402_table_and_current_needs_all_three_steps(
    controls: list[int],
) -> None:
    drive = EmulatedDrive(
        NODE,
        DriveSdoParams(
            heartbeat_producer_time_ms=100,
            tpdo2_transmission_type=50,
            command_watchdog_time_ms=20,
            current_limit_ma=3000,
        ),
    )
    drive.power_on(0.0)
    drive.on_nmt(NmtCommand.START, 0.0)
    state = P.SWITCH_ON_DISABLED
    history: list[int] = []
    previous = 0
    for alive, control in enumerate(controls):
        drive.on_command(encode_command(NODE, 500, control, alive % 16), 0.0)
        state = model_step(state, control, reset_edge=bool(control & 0x4 and not previous & 0x4))
        previous = control
        history.append(control)
        assert drive.power_state is state
        assert drive.power()[1] == (state is P.OPERATION_ENABLED)
        if drive.power()[1]:  # enabled: shutdown, then switch on, then enable operation
            last_off = max(k for k, c in enumerate(history) if not c & 0x8 or c & 0x2)
            assert not history[last_off] & 0xA  # a shutdown (fault reset bit aside) ...
            assert 0x8 in history[last_off:]  # ... then switch on, then enable operation


def test_a_self_starting_drive_that_resets_with_its_boot_up_lost_is_noticed_and_stays_off() -> None:
    cfg = config(
        "emulator.auto_operational=true",
        "bus.tpdo2_every_n_syncs=5",
        "driver.command_watchdog_time_ms=10",
    )
    with LockstepSession.from_config(cfg) as session:
        fb = session.start()
        plant = session.arm.simulation.plant
        hold_ma = np.array(plant.mj_data.qfrc_bias) / session.drives.torque_per_current_n_m_per_ma
        for _ in range(20):
            fb = session.step(hold_ma)
        assert fb.ok and abs(session.truth().applied_current_ma[NODE - 1]) > 100
        session.arm.faults.drop(["heartbeat"], node_ids=[NODE], max_frames=1)  # the boot-up
        session.arm.faults.power_cycle(NODE)
        sets = [session.step(hold_ma) for _ in range(60)]
        assert session.arm.stats().faults.dropped == 1
        noticed = next(k for k, s in enumerate(sets) if s.state is DriverState.FAULT)
        assert noticed <= 3
        (fault,) = [f for f in sets[noticed].faults if isinstance(f, DriveFault)]
        assert fault.node_id == NODE
        assert fault.reason in (FaultReason.DISABLED, FaultReason.FEEDBACK_LOST)
        status = session.arm.status(NODE)
        assert not status.operation_enabled and status.params.command_watchdog_time_ms == 20
        assert session.truth().applied_current_ma[NODE - 1] == 0.0  # never powered again
        assert session.health().drives[NODE - 1].rejected["skipped_counter"] >= 1

        fb = session.reenable()  # the operator's decision: bring-up again, not the defaults
        assert fb.state is DriverState.ENABLED
        assert session.sdo_read(NODE, 0x2201) == 10
        assert session.sdo_read(NODE, 0x1801, 2) == 5
        for _ in range(20):
            fb = session.step(hold_ma)
        assert fb.ok and not fb.faults


def test_tpdo2_missing_beyond_max_missed_slow_is_a_fault() -> None:
    cfg = config("bus.tpdo2_every_n_syncs=5", "driver.max_missed_slow=2")
    with LockstepSession.from_config(cfg) as session:
        session.start()
        for _ in range(10):
            fb = session.step(np.zeros(4))
        session.arm.faults.drop(["tpdo2"], node_ids=[4])
        states = []
        for _ in range(20):
            fb = session.step(np.zeros(4))
            states.append(fb.state)
        first_fault = states.index(DriverState.FAULT)  # at the third TPDO2 missed
        assert 10 <= first_fault < 15 and all(s is DriverState.ENABLED for s in states[:10])
        (fault,) = fb.faults
        assert isinstance(fault, DriveFault) and fault.node_id == 4
        assert fault.reason is FaultReason.SLOW_FEEDBACK_LOST
        assert "3 consecutive TPDO2" in str(fault)
        assert session.health().drives[3].missed_slow >= 3
