"""Right-preconditioned GMRES for a host matrix, with a preconditioner given as a function."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def gmres(apply_a: Callable[[np.ndarray], np.ndarray], precondition: Callable[[np.ndarray], np.ndarray],
          b: np.ndarray, rtol: float, max_vectors: int) -> tuple[np.ndarray, int, float]:  # fmt: skip
    """Solve A x = b from x = 0 by GMRES with the right preconditioner M ~ A^-1: x = M y, y in
    the Krylov space of A M. Right preconditioning minimises the true residual ||b - A x||, so
    the tolerance means what it says whatever the preconditioner. Returns x, the vectors used
    (preconditioner applications) and the relative residual ||b - A x|| / ||b||, measured."""
    beta = float(np.linalg.norm(b))
    if beta == 0.0:
        return np.zeros_like(b), 0, 0.0
    basis = [b / beta]
    zs: list[np.ndarray] = []
    h = np.zeros((max_vectors + 1, max_vectors))
    y = np.zeros(0)
    for j in range(max_vectors):
        z = precondition(basis[j])
        zs.append(z)
        w = apply_a(z)
        for i in range(j + 1):  # modified Gram-Schmidt
            h[i, j] = float(w @ basis[i])
            w = w - h[i, j] * basis[i]
        h[j + 1, j] = float(np.linalg.norm(w))
        e1 = np.zeros(j + 2)
        e1[0] = beta
        y, *_ = np.linalg.lstsq(h[: j + 2, : j + 1], e1, rcond=None)
        estimate = float(np.linalg.norm(e1 - h[: j + 2, : j + 1] @ y))
        if estimate <= rtol * beta or h[j + 1, j] <= 1e-14 * beta:
            break
        basis.append(w / h[j + 1, j])
    x = sum(c * z for c, z in zip(y, zs, strict=True))
    return x, len(zs), float(np.linalg.norm(b - apply_a(x))) / beta
