"""Projection operators [D] and <D> of Hager et al. IV-A: every listed property."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from trocar.geometry import kernel_projection, projection_rank, span_projection

finite = st.floats(-10, 10, allow_nan=False, allow_infinity=False)


@st.composite
def direction_matrices(draw):
    n = draw(st.integers(1, 6))
    k = draw(st.integers(1, 4))
    D = draw(arrays(np.float64, (n, k), elements=finite))
    if draw(st.booleans()) and k > 1:  # make it rank deficient on purpose
        D[:, -1] = D[:, 0] * draw(st.floats(-3, 3))
    return D


@settings(max_examples=200, deadline=None)
@given(direction_matrices())
def test_span_is_symmetric_idempotent_and_complete(D):
    P = span_projection(D)
    K = kernel_projection(D)
    n = D.shape[0]
    assert np.allclose(P, P.T, atol=1e-12)
    assert np.allclose(P @ P, P, atol=1e-10)
    assert np.allclose(P + K, np.eye(n), atol=1e-12)
    assert np.allclose(K @ P, 0.0, atol=1e-10)
    assert np.allclose(P @ K, 0.0, atol=1e-10)
    # [D] D = D: the columns of D lie in the span
    assert np.allclose(P @ D, D, atol=1e-9 * (1 + np.abs(D).max()))
    # rank of the projector equals rank of D
    assert int(round(np.trace(P))) == projection_rank(D)


@settings(max_examples=150, deadline=None)
@given(direction_matrices(), st.floats(0.01, 100).flatmap(lambda c: st.sampled_from([c, -c])))
def test_scale_invariance(D, c):
    assume(np.array_equal(c * D != 0, D != 0))  # c * D must not underflow (a 5e-324 entry times 0.5 is 0)
    assert np.allclose(span_projection(c * D), span_projection(D), atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(direction_matrices())
def test_equivalences_span_of_kernel_and_kernel_of_kernel(D):
    K = kernel_projection(D)
    assert np.allclose(span_projection(K), K, atol=1e-9)
    assert np.allclose(kernel_projection(K), span_projection(D), atol=1e-9)


def test_agrees_with_the_pseudo_inverse_formula():
    rng = np.random.default_rng(1)
    for _ in range(50):
        D = rng.standard_normal((6, rng.integers(1, 4)))
        ref = D @ np.linalg.pinv(D.T @ D) @ D.T
        assert np.allclose(span_projection(D), ref, atol=1e-12)


def test_zero_and_rank_deficient_directions():
    assert np.array_equal(span_projection(np.zeros(3)), np.zeros((3, 3)))
    assert np.array_equal(kernel_projection(np.zeros((3, 2))), np.eye(3))
    D = np.array([[1.0, 2.0], [0.0, 0.0], [0.0, 0.0]])  # rank 1
    assert projection_rank(D) == 1
    assert np.allclose(span_projection(D), np.diag([1.0, 0.0, 0.0]))


def test_single_vector_shape_and_bad_input():
    assert np.allclose(span_projection([0.0, 0.0, 2.0]), np.diag([0.0, 0.0, 1.0]))
    with pytest.raises(ValueError, match="D to be finite"):
        span_projection([np.nan, 0.0, 1.0])
    with pytest.raises(ValueError, match="shape"):
        span_projection(np.zeros((2, 2, 2)))
