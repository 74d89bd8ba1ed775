"""Issue 9's acceptance, end to end against the lock-step emulator (noise on, seeded).

Two expensive runs are shared by the tests of this module:

* ``cli_chain``: ``berthil calibrate`` (seed 11), ``berthil identify``, ``berthil
  calibrate`` again (seed 12), in this process through ``berthil.cli.main``, into one
  results folder;
* ``pushes``: 20 known pushes on the seed-11 emulator, estimated with the chain's
  result files;

and ``api_bridge_run`` calibrates the third seed (13) through the procedure API.

Both use the lean procedure settings of ``calibration_helpers.LEAN_PROCEDURE`` (one
weight, four poses, short windows) to keep the suite fast; the default settings are
measured by ``tools/bench_calibrate_commands.py`` and ``tools/compare_force_inverses.py``.
"""

from __future__ import annotations

import contextlib
import io
import math
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest
from calibration_helpers import LEAN_PROCEDURE, plant_gravity_n_m

from berthil.calibration import (
    CalibrationFileError,
    ExternalForceEstimator,
    ForceInverse,
    load_bridge_calibration,
    load_calibration,
    load_gravity_parameters,
)
from berthil.calibration.calibrate import calibrate_bridges
from berthil.calibration.force_check import (
    DEFAULT_PUSH_GROUPS,
    PushRecord,
    emulator_push_hooks,
    evaluate_pushes,
    push_cases,
    record_pushes,
)
from berthil.calibration.identify import (
    IdentificationSettings,
    largest_gravity_torque_n_m,
    random_feasible_poses,
)
from berthil.calibration.procedure import HeldArm, WorldOperator
from berthil.calibration.results import (
    BridgeCalibrationRecord,
    GravityParametersRecord,
    make_estimator,
)
from berthil.cli.main import main
from berthil.config import BerthilConfig, load_config
from berthil.drives import DriveSet
from berthil.model import ArmModel
from berthil.session import LockstepSession

SEED_CLI_FIRST, SEED_CLI_SECOND, SEED_API = 11, 12, 13
PUSH_FROM_THE_START = (
    "emulator.world.forces=[{profile: step, start_s: 0.2, duration_s: null,"
    " peak_force_n: [0.5, -0.5, 0.5]}]"
)
"""A push as an experiment layer scripts it (push_fig5.yaml), on for the whole run."""
PUSH_SEED = 4


def _cfg(seed: int, *extra: str) -> BerthilConfig:
    return load_config([], [*LEAN_PROCEDURE, f"emulator.seed={seed}", *extra])


def _true_bridges(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The emulator's true scales and offsets for ``seed`` (its truth, for scoring)."""
    with LockstepSession.from_config(_cfg(seed)) as session:
        truth = session.truth()
    return truth.bridge_scale_counts_per_n_m, truth.bridge_offset_counts


def _cli(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def _sets(*assignments: str) -> list[str]:
    return [x for a in assignments for x in ("--set", a)]


@pytest.fixture(scope="module")
def model() -> ArmModel:
    return ArmModel.from_mjcf()


@dataclass(frozen=True)
class CliChain:
    results: Path
    first: BridgeCalibrationRecord
    gravity: GravityParametersRecord
    second: BridgeCalibrationRecord
    outputs: dict[str, str]


@pytest.fixture(scope="module")
def cli_chain(tmp_path_factory: pytest.TempPathFactory, model: ArmModel) -> CliChain:
    results = tmp_path_factory.mktemp("results")
    sets = _sets(*LEAN_PROCEDURE, f"calibration.results_dir={results}")
    names = {"robot": model.robot_name, "joint_names": model.joint_names}
    outputs: dict[str, str] = {}
    steps = (
        ("calibrate", SEED_CLI_FIRST),
        ("identify", SEED_CLI_FIRST),
        ("calibrate", SEED_CLI_SECOND),
    )
    for step, (command, seed) in enumerate(steps):
        # the first seed's runs carry an experiment's scripted push: calibration must leave
        # it out (the results are scored against the arm's truth below)
        world = _sets(PUSH_FROM_THE_START) if seed == SEED_CLI_FIRST else []
        code, out, err = _cli([command, *sets, *_sets(f"emulator.seed={seed}"), *world])
        assert code == 0, err
        outputs[f"{step}:{command}"] = out
        if step == 0:
            first = load_bridge_calibration(results / "bridge_calibration.yaml", **names)
        elif step == 1:
            gravity = load_gravity_parameters(
                results / "gravity_parameters.yaml", calibration=first
            )
    second = load_bridge_calibration(results / "bridge_calibration.yaml", **names)
    return CliChain(results, first, gravity, second, outputs)


@pytest.fixture(scope="module")
def api_bridge_run(model: ArmModel) -> BridgeCalibrationRecord:
    """The third seed through the procedure API: ``calibrate_bridges`` in a lock-step session."""
    cfg = _cfg(SEED_API)
    with (
        LockstepSession.from_config(cfg) as session,
        HeldArm.start(session, model, cfg.calibration) as arm,
    ):
        run = calibrate_bridges(arm, WorldOperator.of_world(session.world), cfg.calibration)
    return run.record(
        robot=model.robot_name, created_utc=datetime.now(timezone.utc), emulator_seed=SEED_API
    )


@dataclass(frozen=True)
class Pushes:
    estimator: ExternalForceEstimator
    records: list[PushRecord]


@pytest.fixture(scope="module")
def pushes(cli_chain: CliChain, model: ArmModel) -> Pushes:
    """20 known pushes on the emulator the first ``berthil calibrate`` / ``identify`` ran
    against (seed 11), estimated with their result files."""
    cfg = _cfg(SEED_CLI_FIRST, "calibration.procedure.settle_cycles=15")
    cal = cfg.calibration
    estimator = make_estimator(cli_chain.first, cli_chain.gravity, cal.external_force)
    with LockstepSession.from_config(cfg) as session, HeldArm.start(session, model, cal) as arm:
        limits = IdentificationSettings.from_config(cal, session.drives)
        cases = push_cases(
            model,
            DEFAULT_PUSH_GROUPS,
            force_range_n=(2.0, 10.0),
            margin_rad=limits.margin_rad,
            torque_limit_n_m=limits.torque_limit_n_m,
            seed=PUSH_SEED,
        )
        records = record_pushes(
            arm,
            cases,
            emulator_push_hooks(session),
            window_cycles=20,
            max_speed_rad_per_s=math.radians(180.0),
        )
    return Pushes(estimator, records)


# --------------------------------------------------------------------------- bridges


@pytest.mark.parametrize("seed", [SEED_CLI_FIRST, SEED_CLI_SECOND, SEED_API])
def test_scales_and_offsets_match_the_emulator_truth(
    seed: int, request: pytest.FixtureRequest
) -> None:
    """Scales within 0.5 %, offsets within 0.5 % of full scale (seeds 11 and 12 through
    ``berthil calibrate --set emulator.seed=N``, seed 13 through the procedure API)."""
    if seed == SEED_API:
        fit = request.getfixturevalue("api_bridge_run")
    else:
        chain = request.getfixturevalue("cli_chain")
        fit = chain.first if seed == SEED_CLI_FIRST else chain.second
    assert fit.source.emulator_seed == seed
    true_scale, true_offset = _true_bridges(seed)
    full_scale = np.array([j.bridge.adc_max_count for j in DriveSet.load().joints], dtype=float)
    scale_error = fit.scale_counts_per_n_m / true_scale - 1.0
    offset_error = (fit.offset_counts - true_offset) / full_scale
    assert np.all(np.abs(scale_error) <= 0.005), scale_error
    assert np.all(np.abs(offset_error) <= 0.005), offset_error


def test_calibrate_prints_the_table_and_where_it_wrote(cli_chain: CliChain) -> None:
    out = cli_chain.outputs["0:calibrate"]
    for name in ("shoulder_flexion", "humeral_rotation", "scale", "offset", "residual RMS"):
        assert name in out
    assert "current saturated" in out and "degraded cycles" in out
    assert "1 scripted world event" in out and "left out" in out  # the push of this run
    for f in ("bridge_calibration.yaml", "bridge_calibration.png"):
        assert f"wrote {cli_chain.results / f}" in out.replace("\n", "")


# --------------------------------------------------------------------------- φ


def _held_out_poses(model: ArmModel, cfg: BerthilConfig) -> np.ndarray:
    limits = IdentificationSettings.from_config(cfg.calibration, DriveSet.load())
    return random_feasible_poses(
        model,
        50,
        np.random.default_rng(99),
        margin_rad=limits.margin_rad,
        torque_limit_n_m=limits.torque_limit_n_m,
    )


def test_phi_predicts_the_true_gravity_torque_at_50_held_out_poses(
    cli_chain: CliChain, model: ArmModel
) -> None:
    """φ·W(q) of ``berthil identify`` against the emulated plant's own gravity torque at
    50 random poses (none of them a waypoint of the excitation): RMS at most 2 % of each
    joint's largest gravity torque."""
    cfg = _cfg(SEED_CLI_FIRST)
    q = _held_out_poses(model, cfg)
    limits = IdentificationSettings.from_config(cfg.calibration, DriveSet.load())
    waypoints = random_feasible_poses(  # the identification's own draw, same seed
        model,
        limits.n_waypoints,
        np.random.default_rng(limits.seed),
        margin_rad=limits.margin_rad,
        torque_limit_n_m=limits.torque_limit_n_m,
    )
    nearest = np.min(np.max(np.abs(q[:, None, :] - waypoints[None, :, :]), axis=2), axis=1)
    assert np.all(nearest > math.radians(2.0))
    gravity = cli_chain.gravity
    predicted = gravity.gravity_regressor().evaluate_many(q) @ gravity.phi.T
    rms = np.sqrt(np.mean((predicted - plant_gravity_n_m(cfg, q)) ** 2, axis=0))
    scale = largest_gravity_torque_n_m(model)
    assert np.all(rms <= 0.02 * scale), rms / scale


def test_identify_reports_rank_condition_convergence_and_validation(cli_chain: CliChain) -> None:
    fit = cli_chain.gravity.fit
    assert fit.rank == len(cli_chain.gravity.regressor.terms)
    assert 1.0 < fit.condition_number < 1000.0
    assert fit.n_validation_poses == 3 and all(x < 0.02 for x in fit.validation_relative_rms)
    out = cli_chain.outputs["1:identify"].replace("\n", "")
    assert f"rank {fit.rank}/{fit.rank}" in out and "condition number" in out
    assert "|φ_RLS − φ_batch|" in out and "held-out RMS [% of max |G|]" in out
    for f in ("gravity_parameters.yaml", "gravity_identification.png"):
        assert f"wrote {cli_chain.results / f}" in out


def test_both_commands_write_small_pngs(cli_chain: CliChain) -> None:
    for name in ("bridge_calibration.png", "gravity_identification.png"):
        data = (cli_chain.results / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and 10_000 < len(data) < 250_000


def test_a_phi_of_another_calibration_is_refused(cli_chain: CliChain) -> None:
    """calibrate, identify, calibrate again: the φ file no longer belongs to the current
    calibration; loading refuses it and names `berthil identify`."""
    cfg = load_config([], [f"calibration.results_dir={cli_chain.results}"])
    model = ArmModel.from_mjcf()
    assert cli_chain.second.calibration_id != cli_chain.first.calibration_id
    with pytest.raises(CalibrationFileError, match=r"identified with bridge calibration") as e:
        load_calibration(cfg.calibration, robot=model.robot_name, joint_names=model.joint_names)
    assert e.value.command == "berthil identify" and "berthil identify" in str(e.value)
    assert "run `berthil identify`" in cli_chain.outputs["2:calibrate"].replace("\n", "")


def test_identify_refuses_to_run_without_a_calibration(tmp_path: Path) -> None:
    code, _, err = _cli(["identify", *_sets(f"calibration.results_dir={tmp_path}")])
    assert code == 2 and "berthil calibrate" in err and "bridge calibration" in err
    assert not (tmp_path / "gravity_parameters.yaml").exists()


# --------------------------------------------------------------------------- F_ext


def test_known_pushes_give_f_ext_within_10_percent_or_0p3_n(
    pushes: Pushes, model: ArmModel
) -> None:
    """20 pushes of 2-10 N along x, y or z, 8 of them near elbow-straight: the SVD
    estimate (default dead zone and threshold) within 10 % or 0.3 N of the truth."""
    ev = evaluate_pushes(pushes.records, pushes.estimator, model)
    near = np.array([g == "near elbow-straight" for g in ev.groups])
    assert near.sum() == 8 and len(ev.groups) == 20
    smin = ev.min_singular_value_m_per_rad  # J nearly singular near elbow-straight
    assert smin[near].max() < smin[~near].min()
    magnitude = np.linalg.norm(ev.f_ext_true_n, axis=1)
    assert np.all((magnitude >= 2.0) & (magnitude <= 10.0))
    assert np.all(ev.within(0.10, 0.3)), ev.error_n
    assert np.all(ev.free_force_n < 0.3)  # untouched: within the same 0.3 N of zero


def test_svd_inverse_against_the_plain_and_damped_pseudo_inverses(
    pushes: Pushes, model: ArmModel
) -> None:
    """On the same pushes: where the threshold drops nothing the SVD inverse is the plain
    pseudo-inverse; the damped one is biased where J is nearly singular."""
    est = pushes.estimator
    svd = evaluate_pushes(pushes.records, est, model)
    pinv = evaluate_pushes(pushes.records, est.replace(method=ForceInverse.PINV), model)
    damped = evaluate_pushes(pushes.records, est.replace(method=ForceInverse.DAMPED), model)
    kept = svd.n_dropped == 0
    assert kept.any()
    assert np.allclose(svd.f_ext_n[kept], pinv.f_ext_n[kept], atol=1e-9)
    near = np.array([g == "near elbow-straight" for g in svd.groups])
    assert np.median(damped.error_n[near]) > 2.0 * np.median(svd.error_n[near])
