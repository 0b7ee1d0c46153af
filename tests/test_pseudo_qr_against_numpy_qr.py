"""The fit's in-place Householder QR (``pseudo._geqrf``: LAPACK dgeqrf from numpy's own
LAPACK, no copies) against ``np.linalg.qr(mode="raw")``: the same reflectors, R and τ bit
for bit (the fit's results do not change), for tall, square and wide blocks, on one BLAS
thread as the fit runs; and the factor reproduces the matrix (the product of its
Householder reflectors applied to R gives A back)."""

from __future__ import annotations

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from estimator.estimation.pseudo import _geqrf


@pytest.mark.parametrize("shape", [(5000, 40), (300, 300), (20, 45), (1, 1), (7000, 131)])
def test_in_place_qr_is_numpy_qr_bit_for_bit(shape):
    a = np.asfortranarray(np.random.default_rng(sum(shape)).normal(size=shape))
    with threadpool_limits(limits=1, user_api="blas"):
        h, tau_ref = np.linalg.qr(a, mode="raw")
        factor = a.copy(order="F")
        tau = _geqrf(factor)
    assert np.array_equal(factor, h.T)
    assert np.array_equal(tau, tau_ref)
    # A = H_1 ⋯ H_k [R; 0], H_i = I − τ_i v_i v_iᵀ, v_i = (0…0, 1, factor[i+1:, i])
    m, n = shape
    back = np.zeros(shape)
    back[: min(m, n)] = np.triu(factor[: min(m, n)])
    for i in reversed(range(len(tau))):
        v = np.zeros(m)
        v[i], v[i + 1 :] = 1.0, factor[i + 1 :, i]
        back -= tau[i] * np.outer(v, v @ back)
    np.testing.assert_allclose(back, a, rtol=0, atol=1e-12 * max(m, n) * np.abs(a).max())
