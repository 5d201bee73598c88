"""Material laws against Warp's automatic differentiation.

The energy W(F) is differentiated by Warp's tape to give P, and the hand-written P(F) (the
material-point residual) is differentiated to give the tangent A = dP/dF.
"""

import numpy as np
import pytest
import warp as wp
from warpknee.kernels.materials import MODEL_NEO_HOOKEAN, MODEL_OGDEN, dev_law, vol_law, vol_point_stress_tangent


@wp.func
def _point_law(model: int, f: wp.mat33d, mu: wp.float64, k: wp.float64, alpha: wp.float64):
    """W, P and A of the whole law with U(J) at the point (no mean dilatation)."""
    w, p, a = dev_law(model, f, mu, alpha)
    u0, u1, u2 = vol_law(model, wp.determinant(f), k)
    pv, av = vol_point_stress_tangent(f, u1, u2)
    return w + u0, p + pv, a + av


@wp.kernel
def _energy(
    fs: wp.array(dtype=wp.mat33d),
    model: int,
    mu: wp.float64,
    k: wp.float64,
    alpha: wp.float64,
    out: wp.array(dtype=wp.float64),
):
    w, p, a = _point_law(model, fs[wp.tid()], mu, k, alpha)
    out[wp.tid()] = w


@wp.kernel
def _stress(
    fs: wp.array(dtype=wp.mat33d),
    model: int,
    mu: wp.float64,
    k: wp.float64,
    alpha: wp.float64,
    out: wp.array(dtype=wp.mat33d),
):
    w, p, a = _point_law(model, fs[wp.tid()], mu, k, alpha)
    out[wp.tid()] = p


@wp.kernel(enable_backward=False)
def _tangent(
    fs: wp.array(dtype=wp.mat33d),
    model: int,
    mu: wp.float64,
    k: wp.float64,
    alpha: wp.float64,
    out: wp.array3d(dtype=wp.float64),
):
    i = wp.tid()
    w, p, a = _point_law(model, fs[i], mu, k, alpha)
    for r in range(9):
        for c in range(9):
            out[i, r, c] = a[r, c]


def _random_f(rng, n):
    f = np.eye(3) + 0.25 * rng.standard_normal((n, 3, 3))
    f[np.linalg.det(f) < 0.2] = np.eye(3)
    return f


@pytest.mark.parametrize(
    "model,alpha", [(MODEL_NEO_HOOKEAN, 0.0), (MODEL_OGDEN, 2.0), (MODEL_OGDEN, 5.0), (MODEL_OGDEN, -2.5)]
)
def test_stress_and_tangent_against_autodiff(model, alpha, rng):
    n = 16
    fs = _random_f(rng, n)
    args = (model, wp.float64(1.7), wp.float64(25.0), wp.float64(alpha))
    f_arr = wp.array(fs, dtype=wp.mat33d, requires_grad=True)

    energy = wp.zeros(n, dtype=wp.float64, requires_grad=True)
    stress = wp.zeros(n, dtype=wp.mat33d, requires_grad=True)
    tape = wp.Tape()
    with tape:
        wp.launch(_energy, dim=n, inputs=[f_arr, *args, energy])
    tape.backward(grads={energy: wp.array(np.ones(n), dtype=wp.float64)})
    p_auto = f_arr.grad.numpy().copy()
    wp.launch(_stress, dim=n, inputs=[f_arr, *args, stress])
    p_hand = stress.numpy()
    assert np.abs(p_auto - p_hand).max() <= 1e-10 * np.abs(p_hand).max()

    tangent = wp.zeros((n, 9, 9), dtype=wp.float64)
    wp.launch(_tangent, dim=n, inputs=[f_arr, *args, tangent])
    a_hand = tangent.numpy()
    a_auto = np.zeros_like(a_hand)
    for r in range(9):
        f_arr.grad.zero_()
        tape = wp.Tape()
        stress = wp.zeros(n, dtype=wp.mat33d, requires_grad=True)
        with tape:
            wp.launch(_stress, dim=n, inputs=[f_arr, *args, stress])
        seed = np.zeros((n, 3, 3))
        seed[:, r // 3, r % 3] = 1.0
        tape.backward(grads={stress: wp.array(seed, dtype=wp.mat33d)})
        a_auto[:, r, :] = f_arr.grad.numpy().reshape(n, 9)
    assert np.abs(a_auto - a_hand).max() <= 1e-9 * np.abs(a_hand).max()
