"""Null-space projection of prioritised task axes (the paper's priority rule).

A skill step lists its controllers highest priority first. Each controller acts
along a task axis; a lower-priority axis must not disturb what the higher ones
do, so it is projected into their null space and renormalised (Gram-Schmidt):

    a_k' = unit( a_k - sum_{j<k, kept} (a_k . q_j) q_j ),   q_j = a_j'

where the sum runs over the axes kept so far. An axis that is (nearly) parallel
to the span of the higher ones has nothing left (``|a_k'| < eps`` before the
renormalisation, measured on the unit input, i.e. ``eps`` is the sine of the
smallest angle to the higher span that still counts); it is dropped (``None``)
with a warning that names it. The translational and the rotational lists are
projected separately (they act on different halves of the twist).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np

#: Default smallest residual (after projection, relative to the unit input) that still counts as an axis.
DEFAULT_EPS = 1e-3


class DegenerateAxisWarning(UserWarning):
    """A task axis was dropped because it is zero, not finite, or lies in the span of higher ones."""


def project_axes(
    axes: Sequence[np.ndarray | Sequence[float] | None],
    eps: float = DEFAULT_EPS,
    names: Sequence[str] | None = None,
) -> list[np.ndarray | None]:
    """Project each axis into the null space of the higher-priority ones (index 0 is highest).

    Args:
        axes: (3,) vectors, any length; ``None`` entries stay ``None`` and constrain nothing.
        eps: an axis whose unit residual after projection is shorter than this is degenerate.
        names: labels for the warnings (defaults to ``axis[i]``).

    Returns:
        One entry per input: a (3,) unit vector orthogonal to every kept higher axis, or
        ``None`` for a dropped axis (zero length, NaN/inf, or parallel to the higher span).
        The kept outputs span the same space as the inputs (up to the dropped ones), and the
        span of the first k kept outputs equals that of the first k inputs.

    Warns:
        DegenerateAxisWarning: once per dropped axis, naming it and why.
    """
    if not (np.isfinite(eps) and 0 < eps < 1):
        raise ValueError(f"project_axes: eps must be in (0, 1), got {eps}")
    labels = list(names) if names is not None else [f"axis[{i}]" for i in range(len(axes))]
    if len(labels) != len(axes):
        raise ValueError(f"project_axes: {len(axes)} axes but {len(labels)} names")
    basis: list[np.ndarray] = []
    out: list[np.ndarray | None] = []
    for label, raw in zip(labels, axes, strict=True):
        if raw is None:
            out.append(None)
            continue
        a = np.asarray(raw, dtype=np.float64).reshape(-1)
        if a.shape != (3,):
            raise ValueError(f"project_axes: {label} must have shape (3,), got {list(np.shape(raw))}")
        n = float(np.linalg.norm(a)) if np.isfinite(a).all() else float("nan")
        if not np.isfinite(n) or n < eps:
            warnings.warn(
                f"{label}: dropped, the axis is {'not finite' if not np.isfinite(n) else 'of zero length'}",
                DegenerateAxisWarning,
                stacklevel=2,
            )
            out.append(None)
            continue
        r = a / n
        for _ in range(2):  # twice: classical Gram-Schmidt re-orthogonalised is numerically exact enough
            for q in basis:
                r = r - (r @ q) * q
        rn = float(np.linalg.norm(r))
        if rn < eps or len(basis) >= 3:
            warnings.warn(
                f"{label}: dropped, it lies in the span of the higher-priority axes "
                f"(residual {rn:.1e} < eps {eps:g}); it has no free direction left",
                DegenerateAxisWarning,
                stacklevel=2,
            )
            out.append(None)
            continue
        q = r / rn
        basis.append(q)
        out.append(q)
    return out


def null_space_basis(axes: Sequence[np.ndarray], eps: float = 1e-9) -> np.ndarray:
    """(m, 3) orthonormal rows spanning the complement of ``span(axes)`` (m = 3 - rank)."""
    if len(axes) == 0:
        return np.eye(3)
    M = np.asarray(axes, dtype=np.float64).reshape(-1, 3)
    _, s, vt = np.linalg.svd(M)
    rank = int((s > eps).sum())
    return vt[rank:].copy()


__all__ = ["DEFAULT_EPS", "DegenerateAxisWarning", "null_space_basis", "project_axes"]
