"""The run statistics of ``berthil run`` (per-cycle observer) equal the same figures computed
from the whole record with numpy, on seeded cycles."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from berthil.loop.controller import LoopState
from berthil.loop.summary import RMS_SKIP_S, RunStatistics

LIMIT_MA = [3000.0, 3000.0, 2000.0, 2000.0]


def test_statistics_equal_numpy_over_the_record() -> None:
    rng = np.random.default_rng(21)
    n = 900
    t = np.arange(n) * 0.01
    states = [LoopState.RUNNING] * (n - 100) + [LoopState.STOPPING] * 100
    x = rng.normal(0.0, 0.1, (n, 3))
    x_r = x + rng.normal(0.0, 0.002, (n, 3))
    f = rng.normal(0.0, 2.0, (n, 3))
    c = np.where(rng.random(n) < 0.8, 1.0, rng.uniform(0.2, 1.0, n))
    sat = rng.random(n) < 0.1
    current = rng.uniform(-3000.0, 3000.0, (n, 4))
    stats = RunStatistics(LIMIT_MA)
    ctl = SimpleNamespace()
    est = SimpleNamespace()
    loop = SimpleNamespace(controller=ctl, estimator=est, session=object())
    for k in range(n):
        loop.state, loop.t_run_s, loop.x_r_m = states[k], float(t[k]), x_r[k].tolist()
        ctl.x_m, ctl.c, ctl.saturated = x[k].tolist(), float(c[k]), bool(sat[k])
        est.f_ext_n = f[k].tolist()
        stats.on_cycle(loop, None, current[k].tolist())  # type: ignore[arg-type]
    running = np.array([s is LoopState.RUNNING for s in states])
    err = np.linalg.norm(x - x_r, axis=1)
    late = running & (t > RMS_SKIP_S)
    assert stats.cycles == n and stats.running_cycles == running.sum()
    assert stats.rms_error_m == pytest.approx(math.sqrt(np.mean(err[late] ** 2)), rel=1e-12)
    assert stats.max_error_m == pytest.approx(err[running].max(), rel=1e-15)
    assert stats.max_f_ext_n == pytest.approx(np.linalg.norm(f, axis=1).max(), rel=1e-15)
    assert stats.c_one_fraction == pytest.approx(np.mean(c[running] == 1.0), rel=1e-15)
    assert stats.min_c == pytest.approx(c[running].min(), rel=1e-15)
    assert stats.saturated_cycles == sat[running].sum()
    frac = np.max(np.abs(current) / np.array(LIMIT_MA), axis=1)
    assert stats.max_current_fraction == pytest.approx(frac.max(), rel=1e-15)
    last = stats.last
    assert last is not None and last.state == "stopping" and last.error_m == 0.0
    assert last.current_fraction == pytest.approx(frac[-1], rel=1e-15)
    with pytest.raises(ValueError, match="3 currents for 4 drives"):
        stats.on_cycle(loop, None, [0.0, 0.0, 0.0])  # type: ignore[arg-type]
