"""A square 3x3-block sparse matrix living on a Warp device."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import warp as wp

from warpknee.fe.sparsity import BlockPattern
from warpknee.kernels import sparse as ks


def flat(a: wp.array) -> wp.array:
    """float64 view (length 3n) of a vec3d array (n): no copy."""
    return wp.array(ptr=a.ptr, dtype=wp.float64, shape=(3 * a.shape[0],), device=a.device, copy=False)


class BlockMatrix:
    """BSR matrix with 3x3 float64 blocks; the pattern is fixed, values change."""

    def __init__(self, pattern: BlockPattern, device: str) -> None:
        self.pattern = pattern
        self.device = device
        self.n = pattern.n_nodes
        self.offsets = wp.array(pattern.offsets, dtype=wp.int32, device=device)
        self.columns = wp.array(pattern.columns, dtype=wp.int32, device=device)
        self.block_rows = wp.array(pattern.block_rows, dtype=wp.int32, device=device)
        self.values = wp.zeros(pattern.n_blocks, dtype=wp.mat33d, device=device)

    @property
    def shape(self) -> tuple[int, int]:
        return (3 * self.n, 3 * self.n)

    def mv(self, x: wp.array, y: wp.array) -> None:
        """y = A x on vec3d arrays."""
        wp.launch(ks.bsr_mv, dim=self.n, inputs=[self.offsets, self.columns, self.values, x, y], device=self.device)

    def apply_dirichlet(self, fixed: wp.array) -> None:
        """Identity rows/columns for constrained dofs (fixed: vec3d of 0/1)."""
        wp.launch(
            ks.bsr_apply_dirichlet,
            dim=self.pattern.n_blocks,
            inputs=[self.block_rows, self.columns, fixed, self.values],
            device=self.device,
        )

    def to_scipy(self) -> sp.csr_matrix:
        """Host copy as scipy CSR (scalar)."""
        p = self.pattern
        data = self.values.numpy()
        bsr = sp.bsr_matrix((data, p.columns, p.offsets), shape=self.shape)
        return bsr.tocsr()

    def to_scipy_bsr(self) -> sp.bsr_matrix:
        """Host copy as scipy BSR (3x3 blocks, sorted columns in each block row), for PARDISO
        (``pardiso.StablePattern`` reads the blocks directly). The values are copied: the
        matrix is reassembled while the factorisation of this copy is still in use."""
        p = self.pattern
        return sp.bsr_matrix((self.values.numpy().copy(), p.columns, p.offsets), shape=self.shape)

    def to_scipy_csc(self) -> sp.csc_matrix:
        """Host copy as scipy CSC (scalar), for the direct solver. The CSC structure and where
        each block entry goes in it depend on the pattern only, so they are worked out once per
        matrix and every later copy is one gather: a fresh BSR-to-CSC conversion took 5 % of a
        stance instant's time on the simplified knee."""
        if getattr(self, "_csc_map", None) is None:
            p = self.pattern
            tag = np.arange(1, 9 * p.n_blocks + 1, dtype=np.float64).reshape(-1, 3, 3)
            csc = sp.bsr_matrix((tag, p.columns, p.offsets), shape=self.shape).tocsc()
            csc.sort_indices()
            dtype = np.int32 if 9 * p.n_blocks < np.iinfo(np.int32).max else np.int64
            self._csc_map = (csc.indptr, csc.indices, (csc.data - 1.0).astype(dtype))
        indptr, indices, where = self._csc_map
        data = self.values.numpy().reshape(-1)[where]
        return sp.csc_matrix((data, indices.copy(), indptr.copy()), shape=self.shape)

    def diagonal_blocks(self) -> np.ndarray:
        p = self.pattern
        diag = p.columns == p.block_rows
        out = np.zeros((self.n, 3, 3))
        out[p.block_rows[diag]] = self.values.numpy()[diag]
        return out
