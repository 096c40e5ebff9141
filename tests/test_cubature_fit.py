"""The greedy NNLS cubature fit always ends, and says how well it fits when it stops short."""

from __future__ import annotations

import numpy as np

from mocapclean.reduce.cubature import _greedy_nnls, fit_cubature


def _duplicated_columns():
    # Columns in twins (equal up to rounding) at a large scale: NNLS weighs one twin and drops the
    # other, whose score against the residual stays at rounding level above zero, so a greedy loop
    # that only stops on the tolerance or on no positive score picks it again and drops it forever.
    rng = np.random.default_rng(0)
    A = np.repeat(rng.standard_normal((3, 2)) * 1e3, 4, axis=1)
    return A * (1 + 1e-13 * rng.standard_normal(A.shape[1]))


def test_a_fit_that_cannot_reach_its_tolerance_ends_with_its_true_error():
    A = _duplicated_columns()
    selected, weights, error = _greedy_nnls(A, tolerance=1e-300, max_elements=50, batch=1)
    assert 0 < selected.size <= A.shape[1] and np.all(weights > 0)
    b = np.append(A.sum(axis=1), 0.1 * np.linalg.norm(A.sum(axis=1)))
    fitted = np.append(A[:, selected] @ weights, 0.1 * np.linalg.norm(A.sum(axis=1)) / A.shape[1] * weights.sum())
    np.testing.assert_allclose(error, np.linalg.norm(b - fitted) / np.linalg.norm(b), rtol=1e-9, atol=1e-15)
    assert error < 1e-10


def test_fit_cubature_respects_its_element_cap():
    rng = np.random.default_rng(1)
    columns = {kind: np.abs(rng.standard_normal((40, 300))) for kind in ("edges", "faces", "hinges")}
    cubature = fit_cubature(columns, tolerance=1e-9, max_elements=25, batch=10)
    for kind, weights in (
        ("edges", cubature.edge_weights),
        ("faces", cubature.face_weights),
        ("hinges", cubature.hinge_weights),
    ):
        assert 0 < weights.size <= 30 and np.all(weights > 0)
        assert 0 <= cubature.errors[kind] < 1
