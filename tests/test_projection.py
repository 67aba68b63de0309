"""Property tests of the null-space projection of prioritised task axes."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gta_core.skills.projection import DegenerateAxisWarning, null_space_basis, project_axes

coord = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
vec = st.tuples(coord, coord, coord).map(np.array)


def _quiet(axes, eps=1e-3):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DegenerateAxisWarning)
        return project_axes(axes, eps=eps)


@settings(max_examples=200, deadline=None)
@given(st.lists(vec, min_size=1, max_size=5))
def test_unit_length_and_orthogonal_to_higher(axes):
    out = _quiet(axes)
    kept = [q for q in out if q is not None]
    for i, q in enumerate(kept):
        assert abs(np.linalg.norm(q) - 1.0) < 1e-9
        for h in kept[:i]:
            assert abs(q @ h) < 1e-9
    assert len(kept) <= 3


@settings(max_examples=200, deadline=None)
@given(st.lists(vec, min_size=1, max_size=5))
def test_span_preserved(axes):
    """Each kept prefix spans exactly what the inputs up to it span (dropped ones added nothing)."""
    out = _quiet(axes)
    for k in range(1, len(axes) + 1):
        kept = [q for q in out[:k] if q is not None]
        if not kept:
            continue
        Q = np.array(kept)
        for a in axes[:k]:
            n = np.linalg.norm(a)
            if n < 1e-3:
                continue
            resid = a / n - Q.T @ (Q @ (a / n))
            assert np.linalg.norm(resid) < 1e-3 + 1e-9  # at most eps left: that is what 'degenerate' means
        for q in kept:  # and the outputs lie in the inputs' span
            A = np.array([a for a in axes[:k] if np.linalg.norm(a) >= 1e-3])
            coef, *_ = np.linalg.lstsq(A.T, q, rcond=None)
            assert np.linalg.norm(A.T @ coef - q) < 1e-6


@settings(max_examples=100, deadline=None)
@given(vec, st.floats(-3, 3).filter(lambda s: abs(s) > 1e-2))
def test_parallel_axis_dropped_with_warning(a, s):
    if np.linalg.norm(a) < 1e-2:
        a = np.array([1.0, 0.0, 0.0])
    with pytest.warns(DegenerateAxisWarning, match="scrape_dir"):
        out = project_axes([a, s * a], names=["force", "scrape_dir"])
    assert out[0] is not None and out[1] is None


def test_zero_nan_and_none_handled():
    with pytest.warns(DegenerateAxisWarning) as rec:
        out = project_axes([[0, 0, 0], [np.nan, 0, 1], None, [0, 0, 2]], names=["zero", "nan", "none", "z"])
    assert out[0] is None and out[1] is None and out[2] is None
    np.testing.assert_allclose(out[3], [0, 0, 1])
    text = " ".join(str(w.message) for w in rec)
    assert "zero" in text and "nan" in text and "none" not in text


def test_fourth_axis_always_dropped_and_example():
    with pytest.warns(DegenerateAxisWarning):
        out = project_axes([[0, 0, -1], [1, 0, 1], [0, 1, 0], [1, 1, 1]])
    np.testing.assert_allclose(out[1], [1, 0, 0], atol=1e-12)  # scrape direction made orthogonal to the push
    np.testing.assert_allclose(out[2], [0, 1, 0], atol=1e-12)
    assert out[3] is None


def test_bad_input_shapes():
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        project_axes([[1, 0]])
    with pytest.raises(ValueError, match="eps"):
        project_axes([[1, 0, 0]], eps=0)


def test_null_space_basis():
    B = null_space_basis([np.array([0, 0, 1.0])])
    assert B.shape == (2, 3)
    np.testing.assert_allclose(B @ [0, 0, 1], 0, atol=1e-12)
    np.testing.assert_allclose(B @ B.T, np.eye(2), atol=1e-12)
    assert null_space_basis([]).shape == (3, 3)
