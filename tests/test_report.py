"""``berthil report`` and the session log of real ``berthil run``s: a short Fig. 5 push run
(lock-step, twice with the same seed), its report, its frames, its determinism; and the
second-order fit on its own."""

from __future__ import annotations

import dataclasses
import json
from collections import Counter
from pathlib import Path

import can
import numpy as np
import pytest

from berthil.cli.main import main
from berthil.log.report import (
    Series,
    clamp_metrics,
    fit_second_order,
    metrics,
    second_order_step,
    step_responses,
)
from berthil.telemetry.keys import KeySpace
from tests.telemetry_helpers import berthil_run, read_log
from tests.telemetry_helpers import truth_results as truth_results  # the fixture

KEYS = KeySpace("bert2")
K_Y, C_Y, M_S = 28.0, 56.0, 2.0
"""The y axis of the run: not push_fig5.yaml's 20 N/m, 40 N·s/m (nor a default), so the
report must score the compliance that ran (its config in the log), not the shipped one."""
PULL_N = -0.84  # 3 cm at K_Y
FIG5_SHORT = [
    "-c", "config/experiments/push_fig5.yaml",
    "--duration-s", "5.5",
    "--set", "controller.trajectory.approach_s=1.0",
    "--set", "controller.safety.stop_hold_s=0.2",
    "--set", f"controller.reference.stiffness_n_per_m=[10, {K_Y}, 10]",
    "--set", f"controller.reference.damping_n_s_per_m=[20, {C_Y}, 20]",
    "--set", "emulator.world.forces=[{profile: step, start_s: 1.5, duration_s: 3.0,"
    f" peak_force_n: [0.0, {PULL_N}, 0.0]}}]",
]  # fmt: skip
"""Fig. 5's y pull with a stiffer y axis, shortened: 1 s approach, a 3 s pull, 1 s of release."""


@pytest.fixture(scope="module")
def fig5(tmp_path_factory: pytest.TempPathFactory, truth_results: Path) -> dict[str, object]:
    """Two lock-step runs of the short Fig. 5 pull with the same seed; a python-can listener
    on the first run's channel counts what the bus carried."""
    listened: Counter[str] = Counter()
    logs = []
    for run in range(2):
        tmp = tmp_path_factory.mktemp(f"fig5_{run}")
        channel = "fig5test"  # the same for both: it is in every frame message
        listener = can.Bus(interface="virtual", channel=channel)
        try:
            logs.append(
                berthil_run(tmp, truth_results, *FIG5_SHORT, "--set", f"bus.channel={channel}")
            )
            while (msg := listener.recv(0)) is not None:
                if run == 0:
                    listened[f"{msg.arbitration_id:03x}:{bytes(msg.data).hex()}"] += 1
        finally:
            listener.shutdown()
    return {"logs": logs, "listened": listened}


def test_report_on_a_fig5_log_finds_the_configured_stiffness(
    fig5: dict[str, object], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = fig5["logs"][0]  # type: ignore[index]
    out = tmp_path / "report"
    assert main(["report", str(log), "-o", str(out)]) == 0
    for name in ("tracking.png", "forces.png", "saturation.png"):
        assert (out / name).stat().st_size > 20_000
    m = json.loads((out / "metrics.json").read_text())
    (push,) = m["pushes"]  # from the log's phase events: the one scripted pull
    assert push["axis"] == "y" and push["start_s"] == pytest.approx(1.5, abs=0.01)
    assert push["settled_force_n"] < 0  # the pull on the hand is along −y ...
    assert push["configured"]["stiffness_n_per_m"] == K_Y
    assert abs(push["stiffness_relative_error"]) < 0.10  # ... and the hand yields along −y
    assert push["damping_n_s_per_m"] == pytest.approx(C_Y, rel=0.15)
    assert push["demand"]["stiffness_n_per_m"] == pytest.approx(K_Y, rel=0.05)  # eq. (8)
    (step,) = m["step_responses"]  # issue 10's Fig. 5 figures, against the truth's force
    assert step["axis"] == "y" and step["force_n"] == pytest.approx(PULL_N, rel=0.02)
    assert step["expected_displacement_m"] == pytest.approx(PULL_N / K_Y, rel=0.02)
    assert step["demand_model_rms_fraction"] < 0.10  # X_d follows eq. (8)'s step response
    truth_after = m["truth"]["tracking_rms_norm_after_skip_m"]  # the true hand's |X - X_r|
    assert truth_after == pytest.approx(m["tracking_rms_norm_after_skip_m"], rel=0.05)
    (true_push,) = m["pushes_truth_force"]  # scored against the emulator's truth
    assert true_push["settled_force_n"] == pytest.approx(PULL_N, rel=0.02)
    assert true_push["stiffness_n_per_m"] == pytest.approx(K_Y, rel=0.10)
    assert m["truth"]["hand_position_rms_m"]["y"] < 1e-4
    assert max(m["demand_tracking_rms_m"].values()) < 1e-3
    assert m["saturation"]["cycles"] == 0 and m["c"]["min"] == 1.0
    assert m["late_cycles"]["count"] == 0  # lock-step
    phases = [e for e in m["events"] if " phase " in e]
    assert phases == ["1.500 phase force_step#1 start", "4.500 phase force_step#1 end"]
    printed = capsys.readouterr().out
    assert "push y at 1.50 s" in printed and f"(configured {K_Y:g})" in printed


def test_every_can_frame_the_bus_carried_is_in_the_log(fig5: dict[str, object]) -> None:
    log = read_log(fig5["logs"][0])  # type: ignore[index]
    listened: Counter[str] = fig5["listened"]  # type: ignore[assignment]
    frames = [json.loads(p) for _, p in log[KEYS.can]]
    logged = Counter(f"{f['id']:03x}:{bytes(f['data']).hex()}" for f in frames)
    assert sum(listened.values()) > 2750 * 9  # bring-up, SYNCs, TPDOs, RPDOs, shutdown
    assert logged - listened == Counter() and listened - logged == Counter()
    assert {f["direction"] for f in frames} == {"rx", "tx"}


def test_two_lockstep_runs_with_the_same_seed_log_identical_payloads(
    fig5: dict[str, object],
) -> None:
    first, second = (read_log(p) for p in fig5["logs"])  # type: ignore[attr-defined]
    assert first.keys() == second.keys()
    assert {KEYS.control, KEYS.drives, KEYS.truth, KEYS.events, KEYS.can} <= first.keys()
    for topic in first:
        a, b = ([p for _, p in log[topic]] for log in (first, second))
        if topic == KEYS.joint_states:  # its Foxglove time stamp is the log time: wall clock
            a, b = ([json.loads(p)["joints"] for p in x] for x in (a, b))
        assert a == b, topic  # byte for byte
    control = [json.loads(p) for _, p in first[KEYS.control]]
    assert [c["cycle"] for c in control] == list(
        range(control[0]["cycle"], control[-1]["cycle"] + 1)
    )
    assert {c["state"] for c in control} == {"running", "stopping"}
    assert max(abs(c["f_ext_n"][1]) for c in control) > 0.4  # real values, not placeholders
    truth = [json.loads(p) for _, p in first[KEYS.truth]]
    by_cycle = {c["cycle"]: c for c in control}
    assert all(t["cycle"] in by_cycle and t["t_s"] == by_cycle[t["cycle"]]["t_s"] for t in truth)


def second_order_response(t_s: np.ndarray, push_n: np.ndarray) -> np.ndarray:
    """ε(t) of M ε̈ + C ε̇ + K ε = u, 20 semi-implicit substeps per sample."""
    x = v = 0.0
    out = np.zeros_like(t_s)
    h = (t_s[1] - t_s[0]) / 20
    for i, u in enumerate(push_n):
        out[i] = x
        for _ in range(20):
            v += h * (u - C_Y * v - K_Y * x) / M_S
            x += h * v
    return out


def test_the_second_order_fit_recovers_stiffness_damping_and_mass() -> None:
    t = np.arange(3000) * 0.002
    push = np.where((t >= 0.5) & (t < 3.5), -0.6, 0.0)
    rng = np.random.default_rng(5)
    eps = second_order_response(t, push) + rng.normal(0.0, 2e-5, t.size)
    fit = fit_second_order(t, eps, push + rng.normal(0.0, 0.05, t.size))
    assert fit.stiffness_n_per_m == pytest.approx(K_Y, rel=0.03)
    assert fit.damping_n_s_per_m == pytest.approx(C_Y, rel=0.05)
    assert fit.mass_kg == pytest.approx(M_S, rel=0.25)
    assert fit.r_squared > 0.99
    flipped = fit_second_order(t, eps, -push)  # the wrong sign of F_ext in eq. (8)
    assert flipped.stiffness_n_per_m < 0


def windup_series(recovers: bool) -> Series:
    """A synthetic log: a clamp from 1 s to 2 s (its phase events); c drops inside it,
    ‖f̂‖ grows while clamped; the error is 20 mm until 2.3 s, then 1 mm (or stays)."""
    t = np.arange(2500) * 0.002  # 5 s at 500 Hz
    n = t.size
    clamped = (t >= 1.0) & (t < 2.0)
    err = np.where(t < 2.3, 0.02, 0.001 if recovers else 0.02)
    x_r = np.zeros((n, 3))
    x = x_r + np.column_stack([err, np.zeros(n), np.zeros(n)])
    current = np.where(clamped, 3000.0, 500.0)
    return Series(
        t_s=t,
        running=np.ones(n, dtype=bool),
        x_m=x,
        x_r_m=x_r,
        x_d_m=x_r.copy(),
        f_ext_n=np.zeros((n, 3)),
        c=np.where(clamped, 0.3, 1.0),
        f_hat_norm=np.where(clamped, 10.0 + 30.0 * (t - 1.0), 10.0),
        k_hat_norm=np.where(clamped, 0.5, 0.1),
        current_ma=np.column_stack([current, -current / 2, np.zeros(n), np.zeros(n)]),
        current_limit_ma=np.full((n, 4), 3000.0),
        saturated=np.zeros((n, 4), dtype=bool),
        lateness_s=np.zeros(n),
        truth_t_s=np.zeros(0),
        truth_hand_m=np.zeros((0, 3)),
        truth_f_ext_n=np.zeros((0, 3)),
        config=None,
        events=[
            {"t_s": 1.0, "kind": "phase", "name": "clamp#1 start"},
            {"t_s": 2.0, "kind": "phase", "name": "clamp#1 end"},
        ],
    )


def test_the_anti_windup_metrics_of_a_clamp_come_from_its_phase_events() -> None:
    m = clamp_metrics(windup_series(recovers=True))
    assert m is not None and m["c_one_fraction_outside"] == 1.0
    (clamp,) = m["clamps"]
    assert (clamp["label"], clamp["start_s"], clamp["end_s"]) == ("clamp#1", 1.0, 2.0)
    assert clamp["max_abs_current_ma"] == 3000.0 and clamp["current_limit_ma"] == 3000.0
    assert clamp["f_hat_norm_at_start_n"] == pytest.approx(10.0)
    assert clamp["f_hat_norm_peak_n"] == pytest.approx(40.0, abs=0.1)
    assert clamp["k_hat_norm_peak"] == pytest.approx(0.5)
    assert clamp["f_hat_norm_peak_in_clamp_n"] == pytest.approx(40.0, abs=0.1)
    assert clamp["k_hat_norm_peak_in_clamp"] == pytest.approx(0.5)
    assert m["max_abs_current_ma"] == 3000.0
    assert clamp["recovery_s"] == pytest.approx(0.3, abs=0.003)  # under 5 mm from 2.3 s
    assert clamp["error_after_release_m"] == pytest.approx(0.001)  # from 4 s (2 s after)
    stuck = clamp_metrics(windup_series(recovers=False))
    assert stuck is not None and stuck["clamps"][0]["recovery_s"] is None
    assert stuck["clamps"][0]["error_after_release_m"] == pytest.approx(0.02)
    no_clamp = dataclasses.replace(windup_series(True), events=[])
    assert clamp_metrics(no_clamp) is None


def test_the_second_order_step_is_eq8_from_rest() -> None:
    t = np.arange(4000) * 0.002
    for m_s, c_s, k_s in ((2.0, 40.0, 20.0), (2.0, 4.0, 20.0), (2.0, 2.0 * np.sqrt(40.0), 20.0)):
        eps = second_order_step(m_s, c_s, k_s, t)
        x = v = 0.0
        h = 0.002 / 20
        numeric = []
        for _ in t:  # semi-implicit Euler, 20 substeps per sample
            numeric.append(x)
            for _ in range(20):
                v += h * (1.0 - c_s * v - k_s * x) / m_s
                x += h * v
        assert np.max(np.abs(eps - np.array(numeric))) < 2e-3 / k_s
        assert eps[0] == pytest.approx(0.0, abs=1e-12)
        assert second_order_step(m_s, c_s, k_s, np.array([100.0]))[0] == pytest.approx(1 / k_s)


def step_series(demand_gain: float, hand_offset_m: float, truth: bool = True) -> Series:
    """A synthetic held hand pushed by 0.3 N along x from 1 s to 19 s (phase events), with
    the paper's Fig. 5 x axis (M_s 2, C_s 20, K_s 10): X_d − X_r is ``demand_gain`` times
    eq. (8)'s response, the hand ``hand_offset_m`` beyond X_d; the truth's F_ext is −0.3 N."""
    t = np.arange(10000) * 0.002  # 20 s at 500 Hz
    n = t.size
    on = (t >= 1.0) & (t <= 19.0)
    response = np.where(on, 0.3 * second_order_step(2.0, 20.0, 10.0, np.maximum(t - 1.0, 0.0)), 0)
    x_r = np.tile([0.2, 0.46, -0.35], (n, 1))
    x_d = x_r.copy()
    x_d[:, 0] += demand_gain * response
    x = x_d.copy()
    x[:, 0] += np.where(on, hand_offset_m, 0.0)
    f_true = np.column_stack([np.where(on, -0.3, 0.0), np.zeros(n), np.zeros(n)])
    k = slice(None, None, 10) if truth else slice(0, 0)
    reference = {"mass_kg": [2.0] * 3, "damping_n_s_per_m": [20.0, 40.0, 20.0],
                 "stiffness_n_per_m": [10.0, 20.0, 10.0]}  # fmt: skip
    return Series(
        t_s=t, running=np.ones(n, dtype=bool), x_m=x, x_r_m=x_r, x_d_m=x_d,
        f_ext_n=0.9 * f_true,  # the sensed force reads 10 % low: not what is scored
        c=np.ones(n), f_hat_norm=np.zeros(n), k_hat_norm=np.zeros(n),
        current_ma=np.zeros((n, 4)), current_limit_ma=np.full((n, 4), 3000.0),
        saturated=np.zeros((n, 4), dtype=bool), lateness_s=np.zeros(n),
        truth_t_s=t[k], truth_hand_m=x[k], truth_f_ext_n=f_true[k],
        config={"controller": {"reference": reference}},
        events=[
            {"t_s": 1.0, "kind": "phase", "name": "force_step#1 start"},
            {"t_s": 19.0, "kind": "phase", "name": "force_step#1 end"},
        ],
    )  # fmt: skip


def test_step_responses_score_the_displacement_against_the_true_force_over_k_s() -> None:
    (step,) = step_responses(step_series(demand_gain=0.93, hand_offset_m=0.003))
    assert step["axis"] == "x" and step["force_n"] == pytest.approx(0.3)
    assert step["expected_displacement_m"] == pytest.approx(0.03)
    assert step["demand_relative_error"] == pytest.approx(-0.07, abs=2e-3)
    assert step["hand_relative_error"] == pytest.approx(-0.07 + 0.1, abs=2e-3)
    assert step["truth_hand_relative_error"] == pytest.approx(-0.07 + 0.1, abs=2e-3)
    assert 0.05 < step["demand_model_rms_fraction"] < 0.07  # 7 % low over most of the push
    (exact,) = step_responses(step_series(demand_gain=1.0, hand_offset_m=0.0))
    assert abs(exact["demand_relative_error"]) < 2e-3
    assert exact["demand_model_rms_fraction"] < 1e-3
    assert step_responses(step_series(1.0, 0.0, truth=False)) == []  # no truth: no figure


def test_a_push_a_stop_cut_short_gets_no_steady_displacement() -> None:
    whole = step_series(demand_gain=1.0, hand_offset_m=0.0)
    (complete,) = step_responses(whole)
    assert complete["ran_to_end"] and complete["cut_at_s"] is None
    assert complete["demand_relative_error"] == pytest.approx(0.0, abs=2e-3)
    # the joint-limit stop at 3 s, 2 s into the 18 s push: the hand is still on its way
    cut = dataclasses.replace(
        whole,
        running=whole.t_s < 3.0,
        events=[
            {"t_s": 1.0, "kind": "phase", "name": "force_step#1 start"},
            {"t_s": 3.0, "kind": "stop", "name": "joint_limit"},
        ],
    )
    (step,) = step_responses(cut)
    assert not step["ran_to_end"] and step["cut_at_s"] == pytest.approx(3.0, abs=0.003)
    for name in ("demand", "hand", "truth_hand"):
        assert step[f"{name}_displacement_m"] is None
        assert step[f"{name}_relative_error"] is None
    assert step["demand_model_rms_fraction"] < 1e-3  # X_d followed eq. (8) while it ran
    no_phases = dataclasses.replace(cut, events=[])  # a log of the robot: pushes by force
    (by_force,) = step_responses(no_phases)
    assert not by_force["ran_to_end"] and by_force["demand_relative_error"] is None


def test_the_metrics_count_the_control_samples_a_log_is_missing() -> None:
    whole = step_series(demand_gain=1.0, hand_offset_m=0.0)
    assert metrics(whole)["missing_samples"] == 0
    kept = np.ones(whole.t_s.size, dtype=bool)
    kept[3000:3350] = False  # 0.7 s of records dropped, as at 1 kHz under load
    kept[5000] = False
    per_sample = (
        "t_s",
        "running",
        "x_m",
        "x_r_m",
        "x_d_m",
        "f_ext_n",
        "c",
        "f_hat_norm",
        "k_hat_norm",
        "current_ma",
        "current_limit_ma",
        "saturated",
        "lateness_s",
    )
    gappy = dataclasses.replace(whole, **{f: getattr(whole, f)[kept] for f in per_sample})
    m = metrics(gappy)
    assert m["missing_samples"] == 351
    assert m["largest_gap_s"] == pytest.approx(0.702)
