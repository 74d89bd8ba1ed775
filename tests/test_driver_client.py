"""The drive client against scripted drives on the virtual bus: bring-up and the cycle."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from can.interfaces import virtual
from fake_drive import MonotonicClock, make_rig

from berthil.config import load_config
from berthil.driver import (
    BootTimeout,
    DeviceMismatch,
    DriveClient,
    DriverState,
    EnableTimeout,
    StateError,
)
from berthil.driver.client import ENABLE_SEQUENCE
from berthil.errors import ConfigError
from berthil.protocol.codec import (
    CounterStatus,
    NmtCommand,
    NmtState,
    StatusBit,
    Statusword,
)


def test_bring_up_configures_every_drive_by_sdo_then_starts_and_enables() -> None:
    with make_rig("bus.heartbeat_producer_time_ms=80", "driver.command_watchdog_time_ms=30") as rig:
        assert rig.client.state is DriverState.ENABLED
        for node_id in (1, 2, 3, 4):
            node = rig.fake.node(node_id)
            assert node.writes == {
                (0x1017, 0): 80,
                (0x1801, 2): 5,
                (0x2201, 0): 30,
                (0x2202, 0): 3000,
            }
            assert node.nmt_log == [NmtCommand.RESET_COMMUNICATION, NmtCommand.START]
            assert node.nmt_state == NmtState.OPERATIONAL
            assert node.enabled
            commands = rig.fake.commands(node_id)
            assert commands, "the enable sequence sends commands"
            assert all(c.current_ma == 0 for c in commands)
            # shutdown, switch on, enable operation: a transition, not a level
            assert [c.control for c in commands] == [0, 8, 9]
            assert [c.control for c in commands] == list(ENABLE_SEQUENCE[:3])
            # the master's alive counter runs 0, 1, 2, ... from NMT start
            assert [c.alive for c in commands] == [k % 16 for k in range(len(commands))]
            assert set(node.command_verdicts) <= {CounterStatus.FIRST, CounterStatus.OK}


def test_identity_mismatch_names_the_drive_and_the_object() -> None:
    with make_rig(bring_up=False) as rig:
        rig.fake.set_identity(3, vendor_id=0xDEADBEEF)
        rig.client.connect()
        with pytest.raises(DeviceMismatch) as info:
            rig.client.configure()
        assert info.value.node_id == 3
        assert "0x1018:01 vendor id" in str(info.value)
        assert info.value.actual == 0xDEADBEEF
        assert rig.client.state is DriverState.CONFIGURING


def test_missing_boot_up_is_a_boot_timeout_naming_the_node() -> None:
    with make_rig("driver.boot_timeout_s=0.2", bring_up=False) as rig:
        rig.fake.node(2).no_bootup = True
        rig.client.connect()
        with pytest.raises(BootTimeout) as info:
            rig.client.configure()
        assert info.value.node_ids == (2,)


def test_enable_timeout_names_the_drive_and_leaves_the_arm_stopped() -> None:
    with make_rig("driver.enable_timeout_s=0.05", bring_up=False) as rig:
        rig.fake.node(4).ignore_enable = True
        client = rig.client
        client.connect()
        client.configure()
        client.start()
        t0 = rig.clock.now_s()
        with pytest.raises(EnableTimeout) as info:
            client.enable()
        assert info.value.node_ids == (4,)
        assert "node 4" in str(info.value)
        # the deadline is the injected clock's: 0.05 s = 25 cycles at 500 Hz
        assert rig.clock.now_s() - t0 == pytest.approx(0.05, abs=0.0021)
        assert client.state is DriverState.STOPPED
        rig.fake.settle()
        for node_id in (1, 2, 3, 4):
            last = rig.fake.commands(node_id)[-1]
            assert (last.current_ma, last.control) == (0, 0)


def test_feedback_set_converts_units_in_joint_order_and_stamps_clock_times() -> None:
    with make_rig() as rig:
        drives = rig.client
        for k, node_id in enumerate((1, 2, 3, 4)):
            node = rig.fake.node(node_id)
            node.position_counts = 40 * (k + 1) - 100  # within the jump margin from 0
            node.velocity_mrad_s = -250 * k
            node.bridge_counts = 321 * (k - 2)
        cycle0 = rig.cycle(np.full(4, 400.0))[0].cycle
        for _ in range(5):  # TPDO2 due every 5 SYNCs: one shows up in these 5
            fb, _ = rig.cycle(np.full(4, 400.0))
            if fb.slow_fresh.any():
                slow = fb
        counts = np.array([-60, -20, 20, 60])
        np.testing.assert_allclose(fb.q_rad, counts * 2 * math.pi / 131072)
        np.testing.assert_allclose(fb.v_rad_s, [0.0, -0.25, -0.5, -0.75])
        assert fb.bridge_counts_list == [-642, -321, 0, 321]  # before the array is made
        np.testing.assert_array_equal(fb.bridge_counts, [-642, -321, 0, 321])
        assert fb.bridge_counts.dtype == np.int64
        # a set built from (or given) arrays gives its array's values as the list
        changed = fb.replace(bridge_counts=np.array([1, 2, 3, 4]))
        assert changed.bridge_counts_list == [1, 2, 3, 4]
        assert fb.bridge_counts_list == [-642, -321, 0, 321]
        np.testing.assert_array_equal(slow.applied_current_ma, [400] * 4)
        assert np.all(slow.statusword & Statusword.OPERATION_ENABLED)
        assert np.all(fb.status & StatusBit.OPERATION_ENABLED)
        assert fb.fresh.all() and not fb.degraded and fb.ok
        assert slow.cycle > cycle0
        assert fb.cycle == cycle0 + 5
        # ManualClock: the set is collected at the SYNC's time, ages are exactly 0
        assert fb.t_s == fb.t_sync_s == rig.clock.now_s()
        np.testing.assert_array_equal(fb.age_s, 0.0)
        assert drives.joint_names == (
            "shoulder_flexion",
            "shoulder_abduction",
            "humeral_rotation",
            "elbow_flexion",
        )


def test_tpdo2_arrives_on_every_nth_sync_and_is_waited_for() -> None:
    with make_rig() as rig:
        slow = [rig.cycle()[0].slow_fresh.all() for _ in range(15)]
        assert sum(slow) == 3
        due = [k for k, s in enumerate(slow) if s]
        assert due[1] - due[0] == due[2] - due[1] == 5
        assert rig.client.health().drives[0].missed_slow == 0


def test_held_feedback_ages_by_the_injected_clock() -> None:
    with make_rig() as rig:
        rig.cycle()
        rig.fake.node(2).silent_syncs = 2
        fb1, _ = rig.cycle()
        fb2, _ = rig.cycle()
        period = rig.client.cycle_period_s
        assert fb1.degraded and fb2.degraded
        assert not fb2.fresh[1] and fb2.fresh[[0, 2, 3]].all()
        assert fb2.age_s[1] == pytest.approx(2 * period, abs=1e-12)
        health = rig.client.health().drives[1]
        assert health.missed_cycles == 2 and health.missed_streak == 2
        assert rig.client.state is DriverState.ENABLED
        fb3, _ = rig.cycle()
        assert fb3.fresh.all() and fb3.age_s[1] == 0.0
        assert rig.client.health().degraded_cycles == 2
        assert rig.client.health().drives[1].missed_streak == 0  # the healthy cycle ends it


def test_other_services_are_dispatched_while_cycling_and_sdo_works_between_cycles() -> None:
    with make_rig() as rig:
        rig.cycle()
        before = rig.client.health().drives[2]
        rig.fake.inject(0x703, bytes([NmtState.OPERATIONAL]))  # heartbeat of node 3
        rig.fake.inject(0x083, bytes(8))  # EMCY "no error" (error reset) of node 3
        fb, _ = rig.cycle()
        after = rig.client.health().drives[2]
        assert after.heartbeats == before.heartbeats + 1
        assert after.emergencies == before.emergencies + 1
        assert fb.fresh.all() and rig.client.state is DriverState.ENABLED
        assert rig.client.sdo_read(2, 0x2200) == 131072  # encoder resolution
        assert rig.client.sdo_read(4, 0x1018, 2) == 2  # product code
        fb, _ = rig.cycle()
        assert fb.fresh.all()


def test_stop_sends_zero_with_enable_off_for_stop_cycles_then_enable_again() -> None:
    with make_rig("driver.stop_cycles=4") as rig:
        rig.cycle(np.full(4, 700.0))
        mark = rig.mark()
        rig.client.stop()
        assert rig.client.state is DriverState.STOPPED
        assert rig.commands_since(mark) == {n: [(0, 0)] * 4 for n in (1, 2, 3, 4)}
        _, report = rig.cycle(np.full(4, 700.0))
        assert not report.applied and report.control == 0
        np.testing.assert_array_equal(report.current_ma, 0)
        rig.client.enable()
        _, report = rig.cycle(np.full(4, 700.0))
        assert report.applied
        np.testing.assert_array_equal(report.current_ma, 700)


def test_shutdown_stops_puts_drives_pre_operational_and_is_safe_twice() -> None:
    with make_rig() as rig:
        rig.cycle(np.full(4, 100.0))
        rig.client.shutdown()
        rig.client.shutdown()
        assert rig.client.state is DriverState.CLOSED
        rig.fake.settle()
        for node_id in (1, 2, 3, 4):
            assert rig.fake.node(node_id).nmt_log[-1] == NmtCommand.ENTER_PRE_OPERATIONAL
            last = rig.fake.commands(node_id)[-1]
            assert (last.current_ma, last.control) == (0, 0)
        with pytest.raises(StateError):
            rig.client.sync()
        assert rig.channel in virtual.channels  # the fake's bus only
        assert len(virtual.channels[rig.channel]) == 1


def test_cycle_calls_out_of_order_are_state_errors() -> None:
    with make_rig(bring_up=False) as rig:
        with pytest.raises(StateError, match="send_commands"):
            rig.client.send_commands(np.zeros(4))
        rig.client.bring_up()
        with pytest.raises(StateError, match="sync"):
            rig.client.collect()
        rig.client.sync()
        with pytest.raises(StateError, match="collect"):
            rig.client.sync()
        rig.client.collect()
        with pytest.raises(StateError, match=r"enable\(\) is not allowed in state ENABLED"):
            rig.client.enable()


def test_many_real_time_cycles_are_all_fresh() -> None:
    # A host stall longer than the feedback timeout (the machine's two cores shared with
    # the rest of the suite) makes a cycle degraded, as it should; what is checked is that
    # a run without one has every cycle fresh, so a run with a stall is run again (at most
    # three times). A client that loses feedback by itself fails all three.
    for _attempt in range(3):
        with make_rig(clock=MonotonicClock()) as rig:
            clock = rig.clock
            t_next = clock.now_s()
            degraded = 0
            for k in range(300):
                t_next += rig.client.cycle_period_s
                clock.sleep_until(t_next)
                rig.client.sync()
                fb = rig.client.collect()
                degraded += fb.degraded
                rig.client.send_commands(np.full(4, float(k % 50)))
            state = rig.client.state
            health = rig.client.health()
        if degraded == 0:
            break
    assert degraded == 0
    assert state is DriverState.ENABLED
    assert all(d.rejected_total == 0 for d in health.drives)
    assert health.drives[0].heartbeat_age_s < 0.25


def test_driver_config_is_strict_and_names_the_key() -> None:
    with pytest.raises(ConfigError, match=r"driver\.max_missed_cycles.*out of range"):
        load_config(overrides=["driver.max_missed_cycles=-1"])
    with pytest.raises(ConfigError, match="did you mean 'feedback_timeout_s'"):
        load_config(overrides=["driver.feedback_timeout=0.1"])
    cfg = load_config()
    assert cfg.driver.max_missed_cycles == 3
    assert cfg.driver.command_watchdog_time_ms == 20


def test_client_refuses_bus_node_ids_that_differ_from_the_drive_parameters() -> None:
    cfg = load_config(overrides=["bus.node_ids=[1, 2, 3, 5]"])
    with pytest.raises(ConfigError, match=r"bus\.node_ids"):
        DriveClient.from_config(cfg)


def test_a_frame_read_late_keeps_its_receive_time_with_a_real_time_clock() -> None:
    from berthil.bus.timestamps import MAX_TRUSTED_AGE_S, frame_age_s

    assert frame_age_s(100.0, wall_now_s=100.25) == pytest.approx(0.25)
    assert frame_age_s(100.0, wall_now_s=99.0) == 0.0  # stamped in the future
    assert frame_age_s(0.0, wall_now_s=MAX_TRUSTED_AGE_S + 1.0) == 0.0  # no stamp at all
    for stamps in (True, False):
        with make_rig() as rig:
            rig.client._rx.rx_timestamps = stamps  # what a MonotonicClock selects
            rig.cycle()
            rig.fake.inject(0x703, bytes([NmtState.OPERATIONAL]))  # read only at the next SYNC
            time.sleep(0.06)  # real time passes; the rig's manual clock stands still
            rig.client.sync()
            rig.client.collect()
            age = rig.client.health().drives[2].heartbeat_age_s
            if stamps:
                assert 0.06 <= age < 1.0  # placed on the clock by its receive stamp
            else:
                assert age == 0.0  # read now, by the simulated clock
