"""Controller R: strict priorities (hypothesis), hard limits, solvers, typed failures."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gta_core.errors import NoSolutionFound, RobotError
from gta_core.robot.model import load_robot
from gta_core.robot.qp import (
    QPConfig,
    QPLevel,
    benchmark_step,
    installed_solvers,
    joint_velocity_bounds,
    posture_level,
    solve_levels,
    solve_strict,
    task_levels,
)

ROBOT = load_robot()
DT = 0.01


def _levels(seed: int, n_levels: int, q: np.ndarray) -> list[QPLevel]:
    rng = np.random.default_rng(seed)
    J = ROBOT.jacobian(q)
    rows = []
    for _ in range(n_levels):
        k = int(rng.integers(1, 4))
        rows.append((rng.standard_normal((k, 6)), 0.5 * rng.standard_normal(k)))
    return task_levels(rows, J)


def _q(seed: int, margin: float) -> np.ndarray:
    return ROBOT.random_q(np.random.default_rng(seed + 7), margin=margin)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    n_high=st.integers(1, 3),
    n_low=st.integers(1, 3),
    margin=st.sampled_from([0.0, 0.05, 0.5]),
)
def test_lower_levels_never_change_higher_ones(seed, n_high, n_low, margin):
    q = _q(seed, margin)
    cfg = QPConfig()
    levels = _levels(seed, n_high + n_low, q)
    lb, ub = joint_velocity_bounds(q, ROBOT.q_min, ROBOT.q_max, ROBOT.v_max, DT, cfg)
    alone = solve_strict(levels[:n_high], lb, ub, cfg)
    full = solve_strict(levels + [posture_level(q, ROBOT.q_home, cfg)], lb, ub, cfg)
    for k in range(n_high):
        np.testing.assert_allclose(full.achieved[k], alone.achieved[k], atol=1e-6, err_msg=f"level {k}")
    assert np.all(full.qd >= lb - 1e-9) and np.all(full.qd <= ub + 1e-9)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), mode=st.sampled_from(["strict", "weighted"]), gain=st.floats(0.1, 50.0))
def test_limits_are_never_violated(seed, mode, gain):
    """Requests far beyond the limits, from configurations on or near them: the step stays inside."""
    rng = np.random.default_rng(seed)
    q = ROBOT.random_q(rng)
    at = rng.random(6) < 0.5
    q[at] = np.where(rng.random(at.sum()) < 0.5, ROBOT.q_min[at], ROBOT.q_max[at])
    cfg = QPConfig(mode=mode)
    levels = [QPLevel(np.eye(6), gain * 20 * rng.standard_normal(6), "greedy"), posture_level(q, ROBOT.q_home, cfg)]
    lb, ub = joint_velocity_bounds(q, ROBOT.q_min, ROBOT.q_max, ROBOT.v_max, DT, cfg)
    res = solve_levels(levels, lb, ub, cfg)
    assert np.all(np.isfinite(res.qd))
    assert np.all(np.abs(res.qd) <= ROBOT.v_max + 1e-9)
    q1 = q + res.qd * DT
    assert np.all(q1 >= ROBOT.q_min - 1e-9) and np.all(q1 <= ROBOT.q_max + 1e-9)


def test_strict_first_level_reaches_a_feasible_request_exactly():
    q = ROBOT.q_home
    J = ROBOT.jacobian(q)
    v = np.array([0.05, -0.02, 0.01, 0, 0, 0.1])
    cfg = QPConfig()
    lb, ub = joint_velocity_bounds(q, ROBOT.q_min, ROBOT.q_max, ROBOT.v_max, DT, cfg)
    res = solve_levels(task_levels([(np.eye(6), v)], J) + [posture_level(q, ROBOT.q_home, cfg)], lb, ub, cfg)
    np.testing.assert_allclose(J @ res.qd, v, atol=1e-4)


@pytest.mark.parametrize("solver", installed_solvers())
@pytest.mark.parametrize("mode", ["strict", "weighted"])
def test_every_installed_solver_agrees_with_daqp(solver, mode):
    q = _q(3, 0.3)
    levels = _levels(3, 3, q)
    ref_cfg = QPConfig(mode=mode)
    cfg = QPConfig(solver=solver, mode=mode)
    lb, ub = joint_velocity_bounds(q, ROBOT.q_min, ROBOT.q_max, ROBOT.v_max, DT, cfg)
    ref = solve_levels(levels + [posture_level(q, ROBOT.q_home, ref_cfg)], lb, ub, ref_cfg)
    res = solve_levels(levels + [posture_level(q, ROBOT.q_home, cfg)], lb, ub, cfg)
    np.testing.assert_allclose(res.achieved[0], ref.achieved[0], atol=2e-3)


def test_typed_errors_not_nans():
    with pytest.raises(NoSolutionFound, match="NaN"):
        QPLevel(np.eye(6), np.full(6, np.nan))
    cfg = QPConfig()
    q_out = ROBOT.q_max + 0.5  # far outside: the bounds still pull it back, never an empty box
    lb, ub = joint_velocity_bounds(q_out, ROBOT.q_min, ROBOT.q_max, ROBOT.v_max, DT, cfg)
    assert np.all(lb <= ub)
    with pytest.raises(NoSolutionFound, match="empty"):
        joint_velocity_bounds(np.zeros(6), ROBOT.q_min, ROBOT.q_max, -np.ones(6), DT, cfg)
    with pytest.raises(RobotError, match="not installed"):
        QPConfig(solver="gurobi-nope")
    with pytest.raises(RobotError, match="mode"):
        QPConfig(mode="soft")  # type: ignore[arg-type]


def test_benchmark_step_reports_a_time():
    t = benchmark_step("daqp", "strict", levels=3, repeats=20)
    assert 0 < t < 0.05
