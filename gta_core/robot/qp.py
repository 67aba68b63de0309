"""Controller R: a strict-priority cascade of QPs on joint velocities (and a weighted mode).

Each control step maps the controllers' task rows on the TCP twist, ``A_k xi =
b_k`` (see ``gta_core/skills/base.py``), to joint space with the TCP Jacobian,
``M_k = A_k J(q)`` (k, n), and solves for the joint velocity ``qd`` (rad/s).

**Strict mode** (default). Level ``k`` solves

    min_z  || M_k (qd_{k-1} + N_{k-1} z) - b_k ||^2 + lambda_k ||z||^2
    s.t.   lb <= qd_{k-1} + N_{k-1} z <= ub

where ``qd_{k-1}`` is the solution so far and ``N_{k-1}`` (n, r) an orthonormal
basis of the joint directions that every higher level leaves free (the common
null space of ``M_0 … M_{k-1}``, from SVDs with rank tolerance ``rank_tol``).
Since ``M_i N_{k-1} = 0`` for ``i < k``, a lower level never changes what a
higher level achieved, including when bounds are active; and since ``z = 0`` is
feasible, every level below the first is feasible whenever the first is. This is
the null-space form of "equality on the achieved ``M_i qd``", but it hands the
solvers smaller, well-conditioned problems with no redundant equalities.

``lambda_k`` is a small Tikhonov term plus a singularity-robust term that grows
as the level's smallest singular value drops below ``singular_threshold``
(damped least squares near singularities). A final level pulls the remaining
free directions toward the posture ``q_home`` (``qd = posture_gain (q_home - q)``).

**Weighted mode** (pink-like): one QP,

    min_qd  sum_k w_k ||M_k qd - b_k||^2 + w_p ||qd - qd_posture||^2 + lambda ||qd||^2

with ``w_k = weight_ratio ** k``, under the same bounds.

**Bounds** (hard): ``lb = max(-v_max, limit_gain (q_min - q) / dt)`` and
``ub = min(v_max, limit_gain (q_max - q) / dt)``, so one explicit Euler step
``q + qd dt`` never leaves the position limits and ``|qd| <= v_max``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import qpsolvers
from scipy.linalg import lapack

from gta_core.errors import NoSolutionFound, RobotError

try:  # called directly for the default solver (no qpsolvers wrapper on the hot path)
    import daqp
except ImportError:  # pragma: no cover - then daqp goes through qpsolvers, if it has it
    daqp = None

Mode = Literal["strict", "weighted"]
SOLVERS: tuple[str, ...] = ("daqp", "proxqp", "osqp", "quadprog")

_SOLVER_OPTS: dict[str, dict[str, float | bool | int]] = {
    "osqp": {"eps_abs": 1e-8, "eps_rel": 1e-8, "max_iter": 20000, "verbose": False, "raise_error": False},
    "proxqp": {"eps_abs": 1e-8, "max_iter": 10000},
    "daqp": {},
    "quadprog": {},
}


def installed_solvers() -> list[str]:
    """The QP solvers from :data:`SOLVERS` that qpsolvers can use here, in preference order."""
    avail = set(qpsolvers.available_solvers)
    return [s for s in SOLVERS if s in avail]


@dataclass
class QPLevel:
    """One priority level in joint space: ask for ``M @ qd = r``.

    Attributes:
        M: (k, n) rows on the joint velocity (rad/s).
        r: (k,) desired values (m/s or rad/s).
        name: for messages.
    """

    M: np.ndarray
    r: np.ndarray
    name: str = ""

    def __post_init__(self) -> None:
        self.M = np.atleast_2d(np.asarray(self.M, dtype=np.float64))
        self.r = np.asarray(self.r, dtype=np.float64).reshape(-1)
        if self.M.shape[0] != self.r.shape[0]:
            raise RobotError(f"QP level {self.name!r}: M has {self.M.shape[0]} rows but r has {self.r.shape[0]}")
        if not (np.all(np.isfinite(self.M)) and np.all(np.isfinite(self.r))):
            raise NoSolutionFound(f"QP level {self.name!r}: task rows contain NaN or inf")


@dataclass
class QPConfig:
    """Settings of controller R.

    Attributes:
        solver: one of :func:`installed_solvers` (``daqp`` default).
        mode: ``strict`` cascade or ``weighted`` single QP.
        damping: Tikhonov weight on each level's step (same units as the squared task rows).
        singular_damping: extra damping reached when a level's smallest singular value is 0.
        singular_threshold: singular value below which the extra damping ramps in.
        rank_tol: singular values above this lock their direction for lower levels.
        posture_gain: 1/s, posture level ``qd = gain (q_home - q)``.
        weight_ratio: weighted mode, ``w_k = weight_ratio ** k``.
        posture_weight: weighted mode, weight of the posture term.
        limit_gain: fraction of the distance to a position limit that one step may cover.
        velocity_scale: fraction of the URDF velocity limits used as hard bounds.
    """

    solver: str = "daqp"
    mode: Mode = "strict"
    damping: float = 1e-6
    singular_damping: float = 1e-3
    singular_threshold: float = 0.03
    rank_tol: float = 1e-7
    posture_gain: float = 1.0
    weight_ratio: float = 1e-2
    posture_weight: float = 1e-6
    limit_gain: float = 0.5
    velocity_scale: float = 1.0

    def __post_init__(self) -> None:
        if self.mode not in ("strict", "weighted"):
            raise RobotError(f"QP mode {self.mode!r} is not one of strict, weighted")
        inst = installed_solvers()
        if self.solver not in inst:
            raise RobotError(f"QP solver {self.solver!r} is not installed; installed: {', '.join(inst) or 'none'}")
        if not 0.0 < self.velocity_scale <= 1.0:
            raise RobotError(f"velocity_scale must be in (0, 1], got {self.velocity_scale}")


@dataclass
class QPResult:
    """One control step's solution.

    Attributes:
        qd: (n,) joint velocity, rad/s.
        achieved: per level, (k,) ``M @ qd``.
        residuals: per level, ``||M @ qd - r||``.
        solve_time: seconds spent in the QP solver(s).
    """

    qd: np.ndarray
    achieved: list[np.ndarray] = field(default_factory=list)
    residuals: list[float] = field(default_factory=list)
    solve_time: float = 0.0


def joint_velocity_bounds(
    q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray, v_max: np.ndarray, dt: float, cfg: QPConfig
) -> tuple[np.ndarray, np.ndarray]:
    """(lb, ub), each (n,) rad/s: velocity limits intersected with position limits over ``dt``."""
    if dt <= 0:
        raise RobotError(f"control period dt must be > 0 s, got {dt}")
    v = v_max * cfg.velocity_scale
    if np.any(~np.isfinite(v)) or np.any(v < 0):
        bad = np.flatnonzero(~(v >= 0))
        raise NoSolutionFound(f"joint bounds are empty: velocity limits of joints {bad.tolist()} are {v[bad].tolist()}")
    # A q outside its limits gives a position bound past the velocity box: clip it, so the joint returns at v_max.
    lb = np.maximum(-v, np.minimum(cfg.limit_gain * (q_min - q) / dt, v))
    ub = np.minimum(v, np.maximum(cfg.limit_gain * (q_max - q) / dt, -v))
    return lb, np.maximum(ub, lb)


_DAQP_EXIT = {
    -1: "primal infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "nonconvex problem",
    -6: "initial point infeasible",
}
_EMPTY_ROWS: dict[int, np.ndarray] = {}


def _solve(
    P: np.ndarray, c: np.ndarray, solver: str, C: np.ndarray | None, lo: np.ndarray, hi: np.ndarray
) -> np.ndarray:
    """``argmin 0.5 x'Px + c'x`` s.t. ``lo <= C x <= hi`` (``C`` None: box bounds on ``x`` itself).

    DAQP is called directly (its two-sided constraints and simple bounds need no stacking and no wrapper);
    the other solvers go through qpsolvers with ``C`` stacked as ``[C; -C] x <= [hi; -lo]``.
    """
    if (lo > hi).any():
        raise NoSolutionFound(f"QP bounds are empty: lower {lo.tolist()} above upper {hi.tolist()}")
    scale = float(P.diagonal().max())
    if scale > 0:  # same minimiser; first-order solvers converge far better on a unit-scaled objective
        P, c = P / scale, c / scale
    if solver == "daqp" and daqp is not None:
        if C is None:
            n = P.shape[0]
            C = _EMPTY_ROWS.get(n)
            if C is None:
                C = _EMPTY_ROWS.setdefault(n, np.zeros((0, n)))
        x, _, flag, _ = daqp.solve(P, c, C, hi, lo)
        if flag < 1:
            why = _DAQP_EXIT.get(int(flag), f"exit flag {flag}")
            raise NoSolutionFound(f"QP solver daqp found no solution ({why})")
    else:
        G = h = lb = ub = None
        if C is None:
            lb, ub = lo, hi
        else:
            G, h = np.vstack([C, -C]), np.concatenate([hi, -lo])
        if solver == "osqp":
            import scipy.sparse as sp

            P = sp.csc_matrix(P)
            G = sp.csc_matrix(G) if G is not None else None
        try:
            x = qpsolvers.solve_qp(P, c, G=G, h=h, lb=lb, ub=ub, solver=solver, **_SOLVER_OPTS.get(solver, {}))
        except Exception as e:  # solver-specific exceptions (ValueError from quadprog...)
            raise NoSolutionFound(f"QP solver {solver} failed: {e}") from e
        if x is None:
            raise NoSolutionFound(f"QP solver {solver} found no solution (infeasible bounds or numerical failure)")
    x = np.asarray(x, dtype=np.float64)
    if not np.isfinite(x).all():
        raise NoSolutionFound(f"QP solver {solver} returned non-finite values {x.tolist()}")
    return x


def _svd(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Singular values (descending) and the full (c, c) ``Vt`` of a small (k, c) matrix (LAPACK gesdd, no wrapper)."""
    _, s, vt, info = lapack.dgesdd(A, compute_uv=1, full_matrices=1)
    if info != 0:  # divide and conquer did not converge: the slower, robust driver
        _, s, vt = np.linalg.svd(A, full_matrices=True)
    return s, vt


def _damping_from_smin(smin: float, cfg: QPConfig) -> float:
    ramp = max(0.0, 1.0 - (smin / cfg.singular_threshold) ** 2) if cfg.singular_threshold > 0 else 0.0
    return cfg.damping + cfg.singular_damping * ramp


def solve_strict(levels: Sequence[QPLevel], lb: np.ndarray, ub: np.ndarray, cfg: QPConfig) -> QPResult:
    """The strict cascade (module docstring); ``levels`` ordered highest priority first.

    One SVD per level gives both the level's damping (its smallest singular value) and the null-space
    basis handed to the levels below; the first level (nothing locked yet) is a plain box-bounded QP.
    """
    n = lb.shape[0]
    qd = np.zeros(n)
    N: np.ndarray | None = None  # None: identity (nothing locked yet)
    t_solve = 0.0
    for lvl in levels:
        M = lvl.M
        if M.shape[1] != n:
            raise RobotError(f"QP level {lvl.name!r}: M has {M.shape[1]} columns, expected {n}")
        if M.shape[0] == 0:
            continue
        MN = M if N is None else M @ N
        s, Vt = _svd(MN)
        if s[0] <= cfg.rank_tol:
            continue  # this level only acts on directions the higher levels already fixed
        e = lvl.r - M @ qd
        r = MN.shape[1]
        P = MN.T @ MN
        P.flat[:: r + 1] += _damping_from_smin(float(s[-1]), cfg)
        c = -(MN.T @ e)
        hi = ub - qd
        lo = lb - qd
        if N is not None:  # z = 0 (keep qd) must stay feasible despite rounding
            np.maximum(hi, 0.0, out=hi)
            np.minimum(lo, 0.0, out=lo)
        t0 = time.perf_counter()
        z = _solve(P, c, cfg.solver, N, lo, hi)
        t_solve += time.perf_counter() - t0
        qd = qd + (z if N is None else N @ z)
        rank = int(np.count_nonzero(s > cfg.rank_tol))
        if rank >= r:
            break  # every direction is locked: the levels below cannot act
        N = np.ascontiguousarray(Vt[rank:].T if N is None else N @ Vt[rank:].T)
    return _result(np.minimum(np.maximum(qd, lb), ub), levels, t_solve)


def solve_weighted(levels: Sequence[QPLevel], lb: np.ndarray, ub: np.ndarray, cfg: QPConfig) -> QPResult:
    """One weighted QP (module docstring). The last level is treated as the posture term."""
    n = lb.shape[0]
    Ms, rs, ws = [], [], []
    for k, lvl in enumerate(levels):
        if lvl.M.shape[0] == 0:
            continue
        Ms.append(lvl.M)
        rs.append(lvl.r)
        ws.append(np.full(lvl.M.shape[0], cfg.posture_weight if lvl.name == "posture" else cfg.weight_ratio**k))
    if Ms:  # all levels stacked: P = A' W A, c = -A' W r (one product instead of one per level)
        A = np.concatenate(Ms)
        WA = np.concatenate(ws)[:, None] * A
        P = WA.T @ A
        c = -(WA.T @ np.concatenate(rs))
    else:
        P, c = np.zeros((n, n)), np.zeros(n)
    P.flat[:: n + 1] += cfg.damping
    t0 = time.perf_counter()
    qd = _solve(P, c, cfg.solver, None, lb, ub)
    t_solve = time.perf_counter() - t0
    return _result(np.minimum(np.maximum(qd, lb), ub), levels, t_solve)


def _result(qd: np.ndarray, levels: Sequence[QPLevel], t_solve: float) -> QPResult:
    achieved = [lvl.M @ qd for lvl in levels]
    residuals = []
    for a, lvl in zip(achieved, levels, strict=True):
        d = a - lvl.r
        residuals.append(math.sqrt(float(d @ d)))
    return QPResult(qd=qd, achieved=achieved, residuals=residuals, solve_time=t_solve)


def solve_levels(levels: Sequence[QPLevel], lb: np.ndarray, ub: np.ndarray, cfg: QPConfig) -> QPResult:
    """Dispatch on ``cfg.mode``."""
    return solve_strict(levels, lb, ub, cfg) if cfg.mode == "strict" else solve_weighted(levels, lb, ub, cfg)


def posture_level(q: np.ndarray, q_home: np.ndarray, cfg: QPConfig) -> QPLevel:
    """The final level: ``qd = posture_gain (q_home - q)`` on every joint."""
    return QPLevel(np.eye(q.shape[0]), cfg.posture_gain * (q_home - q), name="posture")


def task_levels(rows_by_priority: Sequence[tuple[np.ndarray, np.ndarray]], J: np.ndarray) -> list[QPLevel]:
    """Joint-space levels from twist rows ``(A (k, 6), b (k,))`` per priority and the TCP Jacobian J (6, n)."""
    return [QPLevel(np.asarray(A) @ J, b, name=f"priority {k}") for k, (A, b) in enumerate(rows_by_priority)]


def benchmark_step(
    solver: str = "daqp", mode: Mode = "strict", levels: int = 3, repeats: int = 300, seed: int = 0
) -> float:
    """Median seconds per control step (all QPs plus the SVDs) on the GP4 at random configurations.

    The step has ``levels`` task levels of 3 rows each (position-like, then axis-like...) plus the posture level.
    """
    from gta_core.robot.model import load_robot

    robot = load_robot()
    cfg = QPConfig(solver=solver, mode=mode)
    rng = np.random.default_rng(seed)
    times: list[float] = []
    for _ in range(repeats):
        q = robot.random_q(rng, margin=0.3)
        J = robot.jacobian(q)
        rows = [
            (rng.standard_normal((2 if k else 3, 6)), 0.1 * rng.standard_normal(2 if k else 3)) for k in range(levels)
        ]
        lv = task_levels(rows, J) + [posture_level(q, robot.q_home, cfg)]
        lb, ub = joint_velocity_bounds(q, robot.q_min, robot.q_max, robot.v_max, 0.01, cfg)
        t0 = time.perf_counter()
        solve_levels(lv, lb, ub, cfg)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


if __name__ == "__main__":  # pragma: no cover
    for s in installed_solvers():
        for m in ("strict", "weighted"):
            print(f"{s:9s} {m:8s} {benchmark_step(s, m) * 1e3:.3f} ms/step")
