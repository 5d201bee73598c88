"""Preconditioned conjugate gradients written with Warp kernels (float64).

Preconditioners:

* ``block-jacobi``: inverse 3x3 nodal diagonal blocks.
* ``amg``: a smoothed-aggregation multigrid V-cycle. The hierarchy (aggregates, prolongators)
  is built once by pyamg on the host with the rigid-body modes as near-null space; every cycle
  (damped-Jacobi smoothing, restriction, prolongation, coarse solve) runs as Warp kernels. When
  the matrix changes only the Galerkin products are refreshed, so the hierarchy is reused
  across Newton steps.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
import warp as wp

from warpknee.kernels import blas
from warpknee.kernels import sparse as ks

from ..matrix import BlockMatrix, flat
from .base import LinearSolver, LinearStats


class Dot:
    """Deterministic chunked dot product into a device scalar slot."""

    def __init__(self, n: int, device: str) -> None:
        self.n = n
        self.device = device
        self.chunks = max(1, -(-n // blas.DOT_CHUNK))
        self.partial = wp.zeros(self.chunks, dtype=wp.float64, device=device)

    def __call__(self, a: wp.array, b: wp.array, out: wp.array, slot: int) -> None:
        wp.launch(blas.dot_partials, dim=self.chunks, inputs=[a, b, blas.DOT_CHUNK, self.partial], device=self.device)
        wp.launch(blas.sum_partials, dim=1, inputs=[self.partial, out, slot], device=self.device)


class BlockJacobi:
    """z = D^-1 r with D the 3x3 diagonal blocks."""

    name = "block-jacobi"

    def __init__(self, matrix: BlockMatrix) -> None:
        self.matrix = matrix
        self.inv = wp.zeros(matrix.n, dtype=wp.mat33d, device=matrix.device)
        self.refresh()

    def refresh(self) -> None:
        m = self.matrix
        wp.launch(ks.bsr_diag_inverse, dim=m.n, inputs=[m.offsets, m.columns, m.values, self.inv], device=m.device)

    def apply(self, r: wp.array, z: wp.array) -> None:
        """r, z: float64 arrays of length 3n."""
        m = self.matrix
        r3 = wp.array(ptr=r.ptr, dtype=wp.vec3d, shape=(m.n,), device=m.device, copy=False)
        z3 = wp.array(ptr=z.ptr, dtype=wp.vec3d, shape=(m.n,), device=m.device, copy=False)
        wp.launch(ks.block_mv, dim=m.n, inputs=[self.inv, r3, z3], device=m.device)


class _DeviceCSR:
    def __init__(self, a: sp.csr_matrix, device: str) -> None:
        a = sp.csr_matrix(a)
        a.sort_indices()
        self.shape = a.shape
        self.device = device
        self.offsets = wp.array(a.indptr.astype(np.int32), dtype=wp.int32, device=device)
        self.columns = wp.array(a.indices.astype(np.int32), dtype=wp.int32, device=device)
        self.values = wp.array(a.data.astype(np.float64), dtype=wp.float64, device=device)

    def mv(self, x: wp.array, y: wp.array) -> None:
        wp.launch(
            ks.csr_mv, dim=self.shape[0], inputs=[self.offsets, self.columns, self.values, x, y], device=self.device
        )


class _Level:
    def __init__(self, a: sp.csr_matrix, p: sp.csr_matrix | None, device: str, sweeps: int) -> None:
        import pyamg

        n = a.shape[0]
        self.n = n
        self.a = _DeviceCSR(a, device)
        d = a.diagonal()
        d = np.where(d != 0.0, d, 1.0)
        self.dinv = wp.array(1.0 / d, dtype=wp.float64, device=device)
        rho = pyamg.util.linalg.approximate_spectral_radius(sp.diags(1.0 / d) @ a)
        self.omega = 4.0 / (3.0 * rho)
        self.sweeps = sweeps
        self.p = _DeviceCSR(p, device) if p is not None else None
        self.r = _DeviceCSR(p.T.tocsr(), device) if p is not None else None
        self.x = wp.zeros(n, dtype=wp.float64, device=device)
        self.b = wp.zeros(n, dtype=wp.float64, device=device)
        self.tmp = wp.zeros(n, dtype=wp.float64, device=device)
        self.res = wp.zeros(n, dtype=wp.float64, device=device)


class SmoothedAggregationAMG:
    """Symmetric V-cycle (equal pre/post damped-Jacobi sweeps) over a pyamg hierarchy."""

    name = "amg"

    def __init__(self, matrix: BlockMatrix, near_null: np.ndarray | None, sweeps: int = 2, max_coarse: int = 500):
        import pyamg

        self.matrix = matrix
        self.device = matrix.device
        self.sweeps = sweeps
        a = matrix.to_scipy()
        b = near_null if near_null is not None else np.ones((a.shape[0], 1))
        ml = pyamg.smoothed_aggregation_solver(
            a.tobsr(blocksize=(3, 3)), B=b, symmetry="hermitian", max_coarse=max_coarse, keep=False
        )
        self.prolongators = [sp.csr_matrix(lvl.P) for lvl in ml.levels[:-1]]
        self._build(a)

    def _build(self, a: sp.csr_matrix) -> None:
        self.levels = []
        for p in self.prolongators:
            self.levels.append(_Level(a, p, self.device, self.sweeps))
            a = (p.T @ a @ p).tocsr()
        coarse = a.toarray()
        self.coarse_inv = wp.array(np.linalg.pinv(coarse, hermitian=True), dtype=wp.float64, device=self.device)
        self.coarse_b = wp.zeros(coarse.shape[0], dtype=wp.float64, device=self.device)
        self.coarse_x = wp.zeros(coarse.shape[0], dtype=wp.float64, device=self.device)

    def refresh(self) -> None:
        """Recompute level operators for new matrix values, keeping the prolongators."""
        self._build(self.matrix.to_scipy())

    def _smooth(self, lvl: _Level) -> None:
        for _ in range(lvl.sweeps):
            wp.launch(
                ks.csr_jacobi_sweep,
                dim=lvl.n,
                inputs=[lvl.a.offsets, lvl.a.columns, lvl.a.values, lvl.dinv, lvl.omega, lvl.b, lvl.x, lvl.tmp],
                device=self.device,
            )
            lvl.x, lvl.tmp = lvl.tmp, lvl.x

    def _cycle(self, k: int) -> None:
        if k == len(self.levels):
            wp.launch(ks.dense_mv, dim=self.coarse_b.shape[0], inputs=[self.coarse_inv, self.coarse_b, self.coarse_x],
                      device=self.device)  # fmt: skip
            return
        lvl = self.levels[k]
        lvl.x.zero_()
        self._smooth(lvl)
        lvl.a.mv(lvl.x, lvl.tmp)
        wp.launch(blas.sub, dim=lvl.n, inputs=[lvl.b, lvl.tmp, lvl.res], device=self.device)
        nxt_b = self.levels[k + 1].b if k + 1 < len(self.levels) else self.coarse_b
        nxt_x = self.levels[k + 1].x if k + 1 < len(self.levels) else self.coarse_x
        lvl.r.mv(lvl.res, nxt_b)
        self._cycle(k + 1)
        if k + 1 < len(self.levels):
            nxt_x = self.levels[k + 1].x
        lvl.p.mv(nxt_x, lvl.tmp)
        wp.launch(blas.axpy, dim=lvl.n, inputs=[1.0, lvl.tmp, lvl.x], device=self.device)
        self._smooth(lvl)

    def apply(self, r: wp.array, z: wp.array) -> None:
        if not self.levels:  # small enough for the coarse solve alone
            wp.launch(ks.dense_mv, dim=self.coarse_b.shape[0], inputs=[self.coarse_inv, r, z], device=self.device)
            return
        top = self.levels[0]
        wp.copy(top.b, r)
        self._cycle(0)
        wp.copy(z, top.x)


class PCGSolver(LinearSolver):
    """Conjugate gradients on the device; convergence checked as ||r|| <= rtol ||b||."""

    name = "pcg"

    def __init__(self, preconditioner: str = "amg", rtol: float = 1e-10, max_iterations: int = 20000) -> None:
        if preconditioner not in ("block-jacobi", "amg"):
            raise ValueError(f"unknown preconditioner {preconditioner!r} (expected 'block-jacobi' or 'amg')")
        self.preconditioner = preconditioner
        self.rtol = rtol
        self.max_iterations = max_iterations
        self._prec = None
        self._matrix = None

    def setup(self, matrix: BlockMatrix, near_null=None, reuse: bool = False) -> None:
        same = self._matrix is matrix and self._prec is not None
        self._matrix = matrix
        if same and reuse:
            self._prec.refresh()
        elif self.preconditioner == "amg":
            self._prec = SmoothedAggregationAMG(matrix, near_null)
        else:
            self._prec = BlockJacobi(matrix)
        if not same:
            n3 = 3 * matrix.n
            d = matrix.device
            self._r = wp.zeros(n3, dtype=wp.float64, device=d)
            self._z = wp.zeros(n3, dtype=wp.float64, device=d)
            self._p = wp.zeros(n3, dtype=wp.float64, device=d)
            self._ap = wp.zeros(matrix.n, dtype=wp.vec3d, device=d)
            self._scalars = wp.zeros(4, dtype=wp.float64, device=d)
            self._dot = Dot(n3, d)

    def solve(self, b: wp.array, x: wp.array) -> LinearStats:
        """b, x: vec3d arrays; x is the initial guess on entry."""
        t0 = time.perf_counter()
        m = self._matrix
        d = m.device
        n3 = 3 * m.n
        xf, bf = flat(x), flat(b)
        apf = flat(self._ap)
        r, z, p, s = self._r, self._z, self._p, self._scalars
        p3 = wp.array(ptr=p.ptr, dtype=wp.vec3d, shape=(m.n,), device=d, copy=False)
        self._dot(bf, bf, s, 3)
        bnorm = float(np.sqrt(s.numpy()[3]))
        if bnorm == 0.0:
            x.zero_()
            return LinearStats(0, 0.0, time.perf_counter() - t0)
        m.mv(x, self._ap)
        wp.launch(blas.sub, dim=n3, inputs=[bf, apf, r], device=d)
        self._prec.apply(r, z)
        wp.copy(p, z)
        self._dot(r, z, s, 0)
        it = 0
        rel = 1.0
        while it < self.max_iterations:
            m.mv(p3, self._ap)
            self._dot(p, apf, s, 1)
            wp.launch(blas.cg_update_xr, dim=n3, inputs=[s, p, apf, xf, r], device=d)
            it += 1
            self._dot(r, r, s, 3)
            rel = float(np.sqrt(max(s.numpy()[3], 0.0))) / bnorm
            if rel <= self.rtol:
                break
            self._prec.apply(r, z)
            self._dot(r, z, s, 2)
            wp.launch(blas.cg_update_p, dim=n3, inputs=[s, z, p], device=d)
            wp.copy(s, s, dest_offset=0, src_offset=2, count=1)
        return LinearStats(it, rel, time.perf_counter() - t0, converged=rel <= self.rtol)
