"""Process life (issue 8 gap 8): clean interpreter exits with the plugin's emulator running,
SIGTERM handled like Ctrl-C, Ctrl-C during start-up is one line, the plugin refuses what it
does not know."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import can
import pytest

from berthil.paths import REPO_ROOT

EXITS = 20

# One interpreter imports berthil once, then forks EXITS children; each opens the plugin bus
# (emulator thread running, MuJoCo stepping), talks to it and returns from main *without*
# shutdown(): a normal interpreter exit each, at the price of a fork.
FORKED_EXITS = textwrap.dedent(
    f"""
    import os, sys
    import can
    import berthil.emulator.plugin, berthil.emulator.runner
    from berthil.config import load_config

    load_config()
    codes = []
    for batch in range({EXITS} // 2):  # two at a time (two cores)
        pids = []
        for k in range(2):
            pid = os.fork()
            if pid == 0:  # real-time mode (the plugin's default): the thread steps MuJoCo
                bus = can.Bus(interface="berthil", channel="exit")
                bus.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
                bus.recv(0.5)
                sys.exit(0)  # no bus.shutdown(): the interpreter must clean up
            pids.append(pid)
        codes += [os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]) for pid in pids]
    print(codes)
    """
)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork (POSIX)")
def test_twenty_interpreter_exits_with_the_plugin_bus_still_open_are_clean() -> None:
    """Without the exit hooks 30 of 40 such exits crashed (SIGSEGV) here: Python tore its
    modules down under the emulator thread still stepping MuJoCo."""
    done = subprocess.run(
        [sys.executable, "-c", FORKED_EXITS],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO_ROOT,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == str([0] * EXITS), done.stderr
    assert "Traceback" not in done.stderr and "not properly shut down" not in done.stderr


def test_unknown_plugin_keywords_are_refused_with_a_hint() -> None:
    with pytest.raises(can.CanInitializationError, match=r"'config' \(did you mean"):
        can.Bus(interface="berthil", channel="kw", config="x.yaml")
    with pytest.raises(can.CanInitializationError, match="must be true or false"):
        can.Bus(interface="berthil", channel="kw", auto_operational="yes")
    with pytest.raises(can.CanInitializationError, match="not CAN FD"):
        can.Bus(interface="berthil", channel="kw", fd=True)


def test_python_cans_generic_keywords_are_taken() -> None:
    with can.Bus(
        interface="berthil", channel="kw", bitrate=500_000, single_handle=True, fd=False
    ) as bus:
        assert bus.arm is not None
        assert bus.arm.cfg.bus.bitrate_bit_per_s == 500_000


def test_an_invalid_plugin_config_file_is_one_line_with_file_line_and_column(
    tmp_path: Path,
) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("bus:\n  control_rate_hz: 500\n  node_ids: [1, 2\n")
    with pytest.raises(can.CanInitializationError) as info:
        can.Bus(interface="berthil", channel="kw", config_files=str(bad))
    text = str(info.value)
    assert "\n" not in text and f"{bad}:4:1: invalid YAML" in text


def berthil(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "berthil", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO_ROOT,
    )


def wait_sigterm_caught(proc: subprocess.Popen[str], timeout_s: float = 20.0) -> None:
    """Until the process catches SIGTERM (its handler is in: berthil's main is running)."""
    deadline = time.monotonic() + timeout_s
    mask = 1 << (signal.SIGTERM - 1)
    while time.monotonic() < deadline:
        status = Path(f"/proc/{proc.pid}/status").read_text().splitlines()
        caught = int(next(ln for ln in status if ln.startswith("SigCgt:")).split()[1], 16)
        if caught & mask:
            return
        time.sleep(0.005)
    raise AssertionError("berthil never installed its SIGTERM handler")


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc")
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_start_up_is_one_line_not_a_traceback(
    sig: signal.Signals, tmp_path: Path
) -> None:
    # no results: start-up is the calibration (seconds), whatever the repository holds;
    # the log in tmp_path, not in the repository's sessions/ (other tests run in parallel)
    proc = berthil(
        "run", "--duration-s", "60", "--no-status",
        "--set", f"calibration.results_dir={tmp_path / 'results'}",
        "--set", f"log.folder={tmp_path / 'sessions'}",
        "--set", "telemetry.zenoh.enabled=false",  # port 7447 may be another test's
    )  # fmt: skip
    wait_sigterm_caught(proc, timeout_s=60.0)  # imports alone took >10 s on a loaded machine
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert err.strip() == f"berthil: interrupted ({sig.name})", err
    assert proc.returncode == 128 + sig


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc")
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_an_import_is_raised_after_the_import(
    sig: signal.Signals, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A module that gets the signal while it is imported (as numpy did at start-up, then
    failing with 'Importing the numpy C-extensions failed') still imports whole; the
    interrupt comes right after the import."""
    from berthil.cli.common import Terminated, terminate_like_interrupt

    name = f"slow_import_{sig.name.lower()}"
    (tmp_path / f"{name}.py").write_text(
        textwrap.dedent(
            f"""
            import os, signal, time
            os.kill(os.getpid(), {int(sig)})
            t_end = time.perf_counter() + 0.2
            while time.perf_counter() < t_end:  # bytecodes run: the handler is called here
                pass
            COMPLETE = True
            """
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    expected = KeyboardInterrupt if sig == signal.SIGINT else Terminated
    with pytest.raises(expected), terminate_like_interrupt():  # noqa: PT012
        module = __import__(name)
        assert module.COMPLETE  # the import was not cut
        time.sleep(2.0)  # the signal again, now outside the import
    assert sys.modules[name].COMPLETE
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handlers restored


def test_sigterm_stops_berthil_emulate_like_ctrl_c_with_its_summary() -> None:
    proc = berthil("emulate", "--duration-s", "60", "--set", "bus.channel=sigterm")
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.startswith("berthil emulate: lockstep arm"):
            break
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert out.startswith("interrupted: ") and "SYNCs" in out
    assert "Traceback" not in err


def test_sigterm_during_berthil_run_is_a_clean_stop_with_its_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """In this process: a timer thread sends SIGTERM once ``berthil run``'s loop handles it
    (its clean stop: hold, then disable); the summary says so and the exit status is 0."""
    from loop_helpers import write_truth_results

    from berthil.cli.main import main
    from berthil.config import load_config

    results = tmp_path / "results"
    write_truth_results(load_config(), results)

    def terminate_when_the_loop_runs() -> None:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            handler = signal.getsignal(signal.SIGTERM)
            if "_install_stop_handlers" in getattr(handler, "__qualname__", ""):
                os.kill(os.getpid(), signal.SIGTERM)
                return
            time.sleep(0.005)

    timer = threading.Thread(target=terminate_when_the_loop_runs, daemon=True)
    timer.start()
    args = [
        "run",
        "--duration-s", "60",
        "--no-status",
        "--set", f"calibration.results_dir={results}",
        "--set", f"log.folder={tmp_path / 'sessions'}",
        "--set", "telemetry.zenoh.enabled=false",
    ]  # fmt: skip
    assert main(args) == 0
    timer.join(1.0)
    out = capsys.readouterr().out
    assert "stopped: operator" in out and "SIGTERM" in out
    assert "state idle" in out  # held, then disabled: 0 mA with shutdown on the wire
