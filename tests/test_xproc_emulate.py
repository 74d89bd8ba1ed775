"""``berthil emulate`` in another process, on the cross-process profile.

The profile is config/hardware/tcp_loopback.yaml.

Each test starts ``berthil emulate`` as a subprocess on a free port of 127.0.0.1 and
reaches it over the ``berthil-tcp`` bus: with the drive client (bring-up to ENABLED,
cycles, the commanded currents coming back in the feedback) and with a plain
``canopen`` master (NMT, SDO identity, PDOs decoded by the EDS mapping). The
subprocess is always ended in teardown; its own summary must count our SYNCs.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Iterator
from typing import NamedTuple

import canopen
import numpy as np
import pytest
from tcp_helpers import Proc, free_port

from berthil.bus.tcp_hub import TcpHub
from berthil.cli.main import main
from berthil.clock import MonotonicClock
from berthil.config import BerthilConfig, load_config
from berthil.driver import DriveClient, DriverState
from berthil.drives import DriveSet
from berthil.paths import DRIVERS_DIR, REPO_ROOT, resolve
from berthil.protocol.codec import decode_feedback_fast

PROFILE = str(REPO_ROOT / "config" / "hardware" / "tcp_loopback.yaml")
EDS = str(DRIVERS_DIR / "bert2_drive.eds")
NODES = (1, 2, 3, 4)


class Emulated(NamedTuple):
    proc: Proc
    address: str
    """The hub's ``host:port``."""
    cfg: BerthilConfig
    """The master's config: the profile on that address."""
    drives: DriveSet


RATE = "bus.control_rate_hz=100"  # both ends: the emulator paces its drives at this rate


@pytest.fixture
def emulate() -> Iterator[Emulated]:
    """``berthil emulate -c tcp_loopback.yaml`` on a free port, and the master's config."""
    address = f"127.0.0.1:{free_port()}"
    proc = Proc.berthil("emulate", "-c", PROFILE, "--set", f"bus.channel={address}", "--set", RATE)
    try:
        proc.wait_for(f"hosting the berthil-tcp bus on {address}")
        proc.wait_for("peer joined: pid")  # the emulated arm is on its bus
        cfg = load_config(
            [PROFILE],
            [
                f"bus.channel={address}",
                "bus.tpdo2_every_n_syncs=5",
                # 100 Hz: a 7.5 ms feedback window, so a loaded shared machine does not make
                # the real-time cycles of this functional test late (latency: bench_xproc)
                RATE,
                "driver.stop_cycles=3",
            ],
        )
        yield Emulated(proc, address, cfg, DriveSet.load(resolve(cfg.drives.params_path)))
    finally:
        proc.close()


def syncs_seen(proc: Proc) -> int:
    """Ctrl-C the emulator; the number of SYNCs its summary reports."""
    assert proc.interrupt() == 0, proc.output()
    match = re.search(r"interrupted: (\d+) SYNCs", proc.output())
    assert match, proc.output()
    return int(match.group(1))


def test_the_drive_client_brings_up_the_arm_of_another_process_and_cycles(
    emulate: Emulated,
) -> None:
    proc, _, cfg, _ = emulate
    clock = MonotonicClock()
    client = DriveClient.from_config(cfg, clock=clock)
    cycles = 60
    try:
        fb = client.bring_up()
        assert client.state is DriverState.ENABLED
        assert fb.fresh.all() and fb.operation_enabled.all()
        q0 = np.radians(cfg.emulator.initial_position_deg)
        np.testing.assert_allclose(fb.q_rad, q0, atol=np.radians(0.5))  # the neutral pose
        currents = np.array([600.0, -400.0, 300.0, -150.0])
        t_next = clock.now_s()
        degraded = 0
        for _ in range(cycles):
            t_next += client.cycle_period_s
            clock.sleep_until(t_next)
            client.sync()
            fb = client.collect()
            client.send_commands(currents)
            assert not fb.faults, fb.faults
            degraded += fb.degraded
        assert degraded <= 3  # real time on a shared machine: a rare late frame is held
        np.testing.assert_array_equal(fb.applied_current_ma, currents)  # TPDO2 of the drives
        assert not np.allclose(fb.q_rad, q0, atol=1e-4)  # the arm moved
        health = client.health()
        assert all(d.rejected_total == 0 for d in health.drives)
        assert all(d.heartbeats > 0 for d in health.drives)
    finally:
        client.shutdown()
    assert syncs_seen(proc) >= cycles


def test_a_plain_canopen_master_starts_identifies_and_decodes_the_arm_of_another_process(
    emulate: Emulated,
) -> None:
    proc, address, cfg, drives = emulate
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.05  # disconnect() waits for one notifier cycle
    network.connect(interface="berthil-tcp", channel=address)
    pdos: list[tuple[int, dict[int, int], bytes]] = []
    try:
        nodes = {}
        for n in NODES:
            node = canopen.RemoteNode(n, EDS)
            node.sdo.RESPONSE_TIMEOUT = 1.0
            network.add_node(node)
            nodes[n] = node
        for node in nodes.values():
            assert node.sdo[0x1018][1].raw == 0x42455254  # identity: vendor id
            assert node.sdo[0x1018][2].raw == 2  # product code
            assert node.sdo[0x1008].raw == "BERT II joint drive"  # segmented upload
            node.sdo[0x1801][2].raw = 2  # TPDO2 every 2nd SYNC (an SDO write that works)
            node.tpdo.read(from_od=True)  # the PDO mapping from the EDS
            for pdo in (node.tpdo[1], node.tpdo[2]):
                pdo.add_callback(
                    lambda p: pdos.append((p.cob_id, {v.index: v.raw for v in p}, bytes(p.data)))
                )
        network.nmt.send_command(0x01)  # NMT start, all nodes
        rounds = 4
        for k in range(1, rounds + 1):
            network.sync.transmit()
            wait_for_count(pdos, lambda c: 0x181 <= c <= 0x184, 4 * k)
        wait_for_count(pdos, lambda c: 0x281 <= c <= 0x284, 8)  # SYNCs 2 and 4
        fast = [(c, v, raw) for c, v, raw in pdos if c < 0x200]
        q0 = np.radians(cfg.emulator.initial_position_deg)
        alive: dict[int, list[int]] = {n: [] for n in NODES}
        for cob_id, values, raw in fast:
            n = cob_id - 0x180
            i = NODES.index(n)
            q = values[0x2100] * drives.rad_per_count[i]  # position, by the EDS mapping
            # near the neutral pose: the unpowered arm sags a little over 4 SYNCs (40 ms)
            assert math.isclose(q, q0[i], abs_tol=np.radians(2.0)), (n, q, q0[i])
            assert abs(values[0x2101]) < 1000  # velocity [mrad/s]: nearly at rest
            assert values[0x2103] == 0  # status bits: not enabled, no fault
            same = decode_feedback_fast(n, raw)  # the berthil codec agrees, CRC checked
            assert (same.bridge_counts, same.alive) == (values[0x2102], values[0x2104])
            alive[n].append(values[0x2104])
        assert all(a == list(range(rounds)) for a in alive.values()), alive
        for cob_id, values, _ in pdos:
            if cob_id >= 0x280:
                assert values[0x6041] & 0x004F == 0x0040  # statusword: switch on disabled
                assert values[0x2106] == 0  # applied current [mA]
    finally:
        network.disconnect()
    assert syncs_seen(proc) == rounds


def wait_for_count(
    items: list[tuple[int, dict[int, int], bytes]],
    pred: Callable[[int], bool],
    count: int,
    timeout_s: float = 2.0,
) -> None:
    deadline = time.monotonic() + timeout_s
    while sum(1 for c, _, _ in items if pred(c)) < count:
        if time.monotonic() > deadline:
            raise AssertionError(f"{count} PDOs expected, got {[hex(c) for c, _, _ in items]}")
        time.sleep(0.002)


def test_emulate_on_the_virtual_bus_says_no_other_process_can_reach_it(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["emulate", "--set", "bus.channel=xproc_note", "--duration-s", "0.05"]) == 0
    out = capsys.readouterr().out
    assert "'virtual' lives in this process only: no other process can reach this arm" in out
    assert "-c config/hardware/tcp_loopback.yaml" in out


def test_emulate_called_in_process_gives_the_process_back_as_it_found_it() -> None:
    """Its GIL switch interval and the frozen heap are for its own run only."""
    import gc
    import sys

    interval, frozen = sys.getswitchinterval(), gc.get_freeze_count()
    argv = ["emulate", "--set", "bus.channel=xproc_restore", "--set"]
    assert main([*argv, "session.gil_switch_interval_s=0.0007", "--duration-s", "0.05"]) == 0
    assert sys.getswitchinterval() == pytest.approx(interval, abs=2e-6)
    assert gc.get_freeze_count() == frozen == 0


def test_bus_serve_runs_a_hub_alone(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["bus", "serve", "-c", PROFILE, "--set", "bus.channel=127.0.0.1:0"]
    assert main([*args, "--duration-s", "0.05"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"serving the berthil-tcp bus on 127\.0\.0\.1:\d+ for 0.05 s", out), out
    assert "done: 0 peers joined" in out
    assert main(["bus", "serve", "--duration-s", "0.05"]) == 2  # the default bus is virtual
    assert "only a berthil-tcp bus has a hub to serve" in capsys.readouterr().err


def test_emulate_joins_a_hub_that_already_runs(capsys: pytest.CaptureFixture[str]) -> None:
    events: list[str] = []
    with TcpHub("127.0.0.1:0", on_event=events.append) as hub:
        args = ["emulate", "-c", PROFILE, "--set", f"bus.channel={hub.address}", "--join-hub"]
        assert main([*args, "--duration-s", "0.05"]) == 0
        assert main([*args[:-1], "--duration-s", "0.05"]) == 2  # hosting: the port is taken
    out = capsys.readouterr()
    assert "hosting" not in out.out
    assert f"{hub.address} is in use" in out.err
    assert [e.split(":")[0] for e in events] == ["peer joined", "peer left"]
