"""Intel MKL PARDISO, the multithreaded supernodal direct solver, called through ctypes.

The binding is this project's own and small: the analysis (ordering and symbolic factorisation,
phase 11) is kept while the matrix's pattern stays the same and only the numeric factorisation
(phase 22) is redone; a symmetric matrix is factorised as symmetric indefinite (mtype -2,
Bunch-Kaufman pivoting with perturbation of tiny pivots) from its upper triangle, any other as
real non-symmetric (mtype 11). The library is the one the ``mkl`` wheel installs (a dependency
on Linux and Windows x86_64); where it is missing, ``available()`` says so and the direct solver
uses SuperLU.

Measured on the knee's first prestrain tangent (``warpknee bench ordering``), this 2-core machine:
the refined knee (213,012 dofs) factorises in 1.9 s (2.8 s with the analysis) against SuperLU's
13.8 s with METIS nested dissection, the simplified knee (30,147 dofs) in 0.10 s (0.14 s)
against 0.17 s with minimum degree.
"""

from __future__ import annotations

import ctypes
import glob
import os
import site
import sys
from ctypes.util import find_library

import numpy as np
import scipy.sparse as sp
import warp as wp

from warpknee.fe.launch import launch_items, per_item
from warpknee.kernels import sparse as ks

_lib = None  # the loaded mkl_rt, or False once looking for it failed

SYMMETRIC_INDEFINITE = -2
NONSYMMETRIC = 11


def _load():
    """mkl_rt: from $WARPKNEE_MKL_RT, the loader's path, or the lib folder of the environment
    or of the user's site (where ``pip install mkl`` puts it)."""
    global _lib
    if _lib is not None:
        return _lib or None
    candidates = [os.environ.get("WARPKNEE_MKL_RT"), find_library("mkl_rt")]
    for prefix in dict.fromkeys((sys.prefix, sys.base_prefix, site.getuserbase())):
        candidates += sorted(glob.glob(os.path.join(prefix, "lib", "libmkl_rt.so*")), key=len)
        candidates += sorted(glob.glob(os.path.join(prefix, "lib", "libmkl_rt*.dylib")), key=len)
        candidates += sorted(glob.glob(os.path.join(prefix, "Library", "bin", "mkl_rt*.dll")), key=len)
    for path in candidates:
        if not path:
            continue
        try:
            lib = ctypes.CDLL(path)
            fn = lib.pardiso
        except (OSError, AttributeError):
            continue
        i32 = ctypes.POINTER(ctypes.c_int32)
        fn.argtypes = [
            ctypes.POINTER(ctypes.c_int64),
            i32,
            i32,
            i32,
            i32,
            i32,
            ctypes.c_void_p,
            i32,
            i32,
            i32,
            i32,
            i32,
            i32,
            ctypes.c_void_p,
            ctypes.c_void_p,
            i32,
        ]
        fn.restype = None
        _lib = lib
        return lib
    _lib = False
    return None


def available() -> bool:
    """Whether MKL's PARDISO can be loaded here."""
    return _load() is not None


class PardisoError(RuntimeError):
    """PARDISO returned an error code (its meaning from MKL's documentation)."""

    MEANINGS = {
        -1: "input inconsistent",
        -2: "not enough memory",
        -3: "reordering problem",
        -4: "zero pivot, numerical factorization or iterative refinement problem",
        -5: "unclassified (internal) error",
        -6: "reordering failed",
        -7: "diagonal matrix is singular",
        -8: "32-bit integer overflow problem",
        -9: "not enough memory for OOC",
        -10: "error opening OOC files",
        -11: "read/write error with OOC files",
    }

    def __init__(self, code: int, phase: int) -> None:
        self.code = code
        super().__init__(f"PARDISO phase {phase} failed: error {code} ({self.MEANINGS.get(code, 'unknown')})")


PRECISIONS = ("double", "single")


class Pardiso:
    """One matrix's PARDISO factorisation. ``factor(a)`` with a square scipy sparse matrix, then
    ``solve(rhs)`` with one or several right-hand sides (columns); ``release()`` frees MKL's
    memory (also done when the object is collected).

    ``reproducible``: MKL's conditional numerical reproducibility (iparm 33), the same answers
    bit for bit from the same matrix; without it their last digits vary with the threads'
    timing. ``precision``: "double", or "single" (iparm 28: the matrix, the right-hand sides and the
    factor in float32). A single-precision factor takes half the memory and, on the refined
    knee's loaded tangent, half the time; its answers are accurate to about 1e-6 only, so the
    direct solver refines them in double precision (``DirectSolver``, precision "mixed")."""

    def __init__(self, precision: str = "double", reproducible: bool = True) -> None:
        if precision not in PRECISIONS:
            raise ValueError(f"unknown PARDISO precision {precision!r} (expected one of {', '.join(PRECISIONS)})")
        lib = _load()
        if lib is None:
            raise RuntimeError("MKL's PARDISO is not installed: pip install mkl")
        self.precision = precision
        self.reproducible = bool(reproducible)
        self._dtype = np.float32 if precision == "single" else np.float64
        self._fn = lib.pardiso
        self._pt = np.zeros(64, dtype=np.int64)  # PARDISO's internal handle; zero before the first call
        self._iparm = np.zeros(64, dtype=np.int32)
        self._mtype = 0
        self._pattern: tuple[np.ndarray, np.ndarray] | None = None
        self._matrix: sp.csr_matrix | None = None
        self.analyses = 0  # how often the ordering and symbolic factorisation ran

    def _defaults(self, mtype: int) -> None:
        ip = self._iparm
        ip[:] = 0
        ip[0] = 1  # these settings, not the solver's defaults
        ip[1] = 2  # METIS nested dissection
        ip[7] = 2  # up to two iterative refinement steps (used where pivots were perturbed)
        ip[9] = 8 if mtype == SYMMETRIC_INDEFINITE else 13  # perturb pivots below 1e-8 (1e-13) of the norm
        # no scaling and no weighted matching (MKL's defaults for the non-symmetric type): on the
        # knee's tangents the matching doubles the analysis and leaves a larger residual
        ip[10] = 0
        ip[12] = 0
        ip[17] = -1  # report the factor's nonzeros
        ip[20] = 1  # Bunch-Kaufman 1x1 and 2x2 pivots
        ip[34] = 1  # zero-based indices
        # conditional numerical reproducibility: the threads' shares of the factorisation fixed,
        # so that the same matrix gives the same answers bit for bit (without it, a last-digit
        # difference from one factorisation to the next can take Newton along another path);
        # on the simplified knee's stance tangents it costs a fifth more per factorisation
        ip[33] = 1 if self.reproducible else 0
        if self.precision == "single":
            ip[27] = 1  # float32 matrix, right-hand sides and factor
            # pivots below 1e-6 of the norm perturbed (1e-13 is under float32's resolution), and
            # no refinement here: it would be in single precision too; the caller refines in double
            ip[9] = 6
            ip[7] = 0

    def _call(self, phase: int, a: sp.csr_matrix | None, b: np.ndarray | None = None) -> np.ndarray | None:
        i32 = ctypes.c_int32
        n = self._pattern[0].size - 1 if self._pattern is not None else 0
        nrhs = 1 if b is None or b.ndim == 1 else b.shape[1]
        err = i32(0)
        x = None
        if b is not None:
            b = np.asfortranarray(b, dtype=self._dtype)
            x = np.zeros_like(b, order="F")
        indptr, indices = self._pattern if self._pattern is not None else (np.zeros(1, np.int32),) * 2
        data = a.data if a is not None else np.zeros(0, dtype=self._dtype)
        pt = self._pt.ctypes.data_as(ctypes.POINTER(ctypes.c_int64))
        ip = self._iparm.ctypes.data_as(ctypes.POINTER(i32))
        null = ctypes.POINTER(i32)()
        self._fn(
            pt,
            ctypes.byref(i32(1)),
            ctypes.byref(i32(1)),
            ctypes.byref(i32(self._mtype)),
            ctypes.byref(i32(phase)),
            ctypes.byref(i32(n)),
            data.ctypes.data,
            indptr.ctypes.data_as(ctypes.POINTER(i32)),
            indices.ctypes.data_as(ctypes.POINTER(i32)),
            null,
            ctypes.byref(i32(nrhs)),
            ip,
            ctypes.byref(i32(0)),
            b.ctypes.data if b is not None else None,
            x.ctypes.data if x is not None else None,
            ctypes.byref(err),
        )
        if err.value != 0:
            raise PardisoError(err.value, phase)
        return x

    def factor(self, m: sp.csr_matrix, mtype: int) -> None:
        """Factorise ``m`` as PARDISO reads it (``pardiso_matrix``: for ``SYMMETRIC_INDEFINITE``
        the upper triangle with every diagonal slot, sorted CSR). The analysis is redone only
        when the pattern or the type changed."""
        indptr, indices = m.indptr.astype(np.int32, copy=False), m.indices.astype(np.int32, copy=False)
        same = (
            self._pattern is not None
            and mtype == self._mtype
            and indptr.size == self._pattern[0].size
            and indices.size == self._pattern[1].size
            and np.array_equal(indptr, self._pattern[0])
            and np.array_equal(indices, self._pattern[1])
        )
        # the values in the factor's precision; PARDISO reads them again when it solves, so kept
        values = sp.csr_matrix((np.ascontiguousarray(m.data, dtype=self._dtype), m.indices, m.indptr), shape=m.shape)
        if not same:
            self.release()
            self._mtype = mtype
            self._defaults(mtype)
            self._pattern = (indptr.copy(), indices.copy())
            self._call(11, values)
            self.analyses += 1
        self._matrix = values
        self._call(22, values)

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """The factorised matrix's inverse applied to ``rhs`` (n or n x k), in float64."""
        return np.ascontiguousarray(self._call(33, self._matrix, rhs), dtype=np.float64)

    @property
    def fill(self) -> int:
        """Nonzeros of the factor (L, or L and U), from the last factorisation."""
        return int(self._iparm[17])

    @property
    def perturbed_pivots(self) -> int:
        return int(self._iparm[13])

    @property
    def inertia(self) -> tuple[int, int]:
        """Positive and negative eigenvalues counted by a symmetric indefinite factorisation."""
        return int(self._iparm[21]), int(self._iparm[22])

    def release(self) -> None:
        if self._pattern is not None and self._fn is not None:
            self._call(-1, None)
        self._pattern = None
        self._matrix = None

    def __del__(self) -> None:
        try:
            self.release()
        except Exception:  # the interpreter is shutting down
            pass


def pardiso_matrix(a: sp.spmatrix, symmetric: bool) -> tuple[sp.csr_matrix, int]:
    """``a`` as PARDISO reads it, with its matrix type: the upper triangle in sorted CSR with
    every diagonal entry stored (zero or not: the symmetric types read the diagonal's slots)
    when ``symmetric``, else the whole matrix."""
    if not symmetric:
        m = a.tocsr()
        m.sort_indices()
        return m, NONSYMMETRIC
    upper = sp.triu(a, format="coo")
    n = upper.shape[0]
    off = upper.row != upper.col
    diag = np.zeros(n)
    np.add.at(diag, upper.row[~off], upper.data[~off])
    rows = np.concatenate([upper.row[off], np.arange(n)])
    cols = np.concatenate([upper.col[off], np.arange(n)])
    data = np.concatenate([upper.data[off], diag])
    m = sp.csr_matrix((data, (rows, cols)), shape=upper.shape)  # COO to CSR keeps explicit zeros
    m.sort_indices()
    return m, SYMMETRIC_INDEFINITE


class StablePattern:
    """PARDISO's matrices from a sequence of matrices of one slot structure (the assembled
    tangent's, zeros included), with a pattern that changes as seldom as it can.

    The tangent's slots for contact cells that are open hold zeros; dropping them keeps the
    factor small (on the simplified knee's first tangent, 2.2 against 10.2 million entries with
    every slot kept) but changes the pattern whenever a contact opens or closes, and PARDISO's
    analysis then runs again: 107 analyses in 114 factorisations of a stance instant, 0.14 s
    each against 0.08 s for the numeric factorisation. So the pattern factorised is the union of
    the slots found nonzero since the last analysis: a matrix whose nonzeros lie within it is
    factorised with explicit zeros and the analysis kept; one with a nonzero outside it adds its
    slots and is analysed again, the slots that stayed zero dropped once they exceed
    ``slack`` of the nonzeros. On that instant it cut the analyses to 66 of 114 only: the loaded
    contact keeps reaching cells it had not touched. The symmetry check reads each entry
    against its transpose's slot.
    """

    def __init__(self, slack: float = 0.1) -> None:
        self.slack = slack
        self._structure: tuple[np.ndarray, np.ndarray] | None = None
        self._checked = None  # the last matrix found to have that structure
        self._order = self._rows = self._cols = self._transpose = self._diag = self._upper = None
        self._block_transpose = None  # BSR input: where each block's mirror block lies
        self._order_dev = None  # BSR input: ``_order`` for the gather kernel
        self._kept: np.ndarray | None = None  # the slots (of the CSR order) factorised now
        self._kept_symmetric = True
        self._stale = True
        self._sel = self._indptr = self._indices = None

    def _learn(self, a: sp.csc_matrix | sp.bsr_matrix) -> None:
        """Index arrays for the slot structure of ``a``: its entries in CSR order, their rows and
        columns, where each entry's transpose lies, the diagonal's slots. The kept pattern
        carries over to the new structure by its slots' rows and columns: the tangent's
        structure grows as contact reaches new cells, and each growth would otherwise cost an
        analysis."""
        n = a.shape[0]
        previous = None
        if self._kept is not None:
            previous = self._rows[self._kept] * n + self._cols[self._kept]  # sorted: CSR order
        self._transpose = self._block_transpose = self._order_dev = None
        if _is_blocks(a):
            self._learn_blocks(a)
        else:
            self._learn_scalars(a)
        self._diag = self._rows == self._cols
        self._upper = self._cols >= self._rows
        self._structure = (a.indptr.copy(), a.indices.copy())
        self._checked = a
        if previous is not None and previous.size:
            keys = self._rows * n + self._cols
            self._kept = previous[np.minimum(np.searchsorted(previous, keys), previous.size - 1)] == keys
        elif previous is not None:
            self._kept = np.zeros(self._rows.size, dtype=bool)
        self._stale = True  # the selection below must be rebuilt for this structure

    def _learn_scalars(self, a: sp.csc_matrix) -> None:
        nnz, n = a.nnz, a.shape[0]
        tag = sp.csc_matrix((np.arange(1, nnz + 1, dtype=np.float64), a.indices, a.indptr), shape=a.shape).tocsr()
        tag.sort_indices()
        self._order = (tag.data - 1).astype(np.int64)
        self._rows = np.repeat(np.arange(n, dtype=np.int64), np.diff(tag.indptr))
        self._cols = tag.indices.astype(np.int64)
        tr = tag.T.tocsr()
        tr.sort_indices()
        symmetric_structure = np.array_equal(tr.indptr, tag.indptr) and np.array_equal(tr.indices, tag.indices)
        # tr's entry k sits at (rows[k], cols[k]) and holds the CSC position + 1 of (cols[k], rows[k])
        if symmetric_structure:
            # CSC position of each entry's transpose, by CSC position: the symmetry check is one gather
            self._transpose = np.empty(nnz, dtype=np.int64)
            self._transpose[self._order] = (tr.data - 1).astype(np.int64)

    def _learn_blocks(self, a: sp.bsr_matrix) -> None:
        """The same maps for a matrix of 3x3 blocks with sorted columns in each block row,
        worked out from the blocks without sorting the scalar entries: block k of block row I
        (its j-th, of c in the row starting at block k0) puts its row i's three entries at CSR
        positions 9 k0 + 3 c i + 3 j + (0, 1, 2). On the refined knee's tangent (20 million
        entries) this and the block symmetry check below replace a CSC copy, a scalar sort and
        a scalar gather per factorisation."""
        if not a.has_sorted_indices:
            raise ValueError("StablePattern: a block matrix needs sorted columns in each block row (sort_indices())")
        nb, nrows = a.indices.size, a.shape[0] // 3
        offsets = a.indptr.astype(np.int64)
        counts = np.diff(offsets)
        brow = np.repeat(np.arange(nrows, dtype=np.int64), counts)
        bcol = a.indices.astype(np.int64)
        k0 = offsets[:-1][brow]
        i = np.arange(3, dtype=np.int64)
        pos = (9 * k0 + 3 * (np.arange(nb) - k0))[:, None, None] + (3 * counts[brow])[:, None, None] * i[None, :, None]
        pos = (pos + i[None, None, :]).reshape(-1)
        self._order = np.empty(9 * nb, dtype=np.int64)
        self._order[pos] = np.arange(9 * nb, dtype=np.int64)
        block, within = np.divmod(self._order, 9)  # entry (i, j) of block k sits at 9 k + 3 i + j
        self._rows = 3 * brow[block] + within // 3
        self._cols = 3 * bcol[block] + within % 3
        keys = brow * nrows + bcol  # ascending: block rows in turn, sorted columns in each
        mirror = bcol * nrows + brow
        where = np.minimum(np.searchsorted(keys, mirror), nb - 1)
        if nb and np.array_equal(keys[where], mirror):
            self._block_transpose = wp.array(where.astype(np.int32), dtype=wp.int32, device="cpu")
        self._order_dev = wp.array(self._order, dtype=wp.int64, device="cpu", copy=False)  # shares _order

    def _same_structure(self, a) -> bool:
        if a is self._checked:  # the symmetry check and the matrix read the same copy
            return True
        if self._structure is None or _is_blocks(a) != (self._order_dev is not None):
            return False
        indptr, indices = self._structure
        same = (
            indptr.size == a.indptr.size
            and indices.size == a.indices.size
            and np.array_equal(indptr, a.indptr)
            and np.array_equal(indices, a.indices)
        )
        self._checked = a if same else None
        return same

    def is_symmetric(self, a: sp.csc_matrix | sp.bsr_matrix, tolerance: float) -> bool:
        """Whether ``a`` equals its transpose to ``tolerance`` of its largest entry."""
        if not self._same_structure(a):
            self._learn(a)
        if _is_blocks(a) and self._block_transpose is not None:
            nb = a.indices.size
            out = wp.empty(nb, dtype=wp.vec2d, device="cpu")
            values = wp.array(np.ascontiguousarray(a.data), dtype=wp.mat33d, device="cpu", copy=False)
            inputs = [per_item(values), values, per_item(self._block_transpose), per_item(out)]
            launch_items(ks.block_asymmetry, nb, inputs, "cpu")
            worst = out.numpy().max(axis=0, initial=0.0)
            return float(worst[0]) <= tolerance * float(worst[1])
        if self._transpose is None:
            return float(abs(a - a.T).max()) <= tolerance * float(abs(a).max()) if a.nnz else True
        data = a.data
        return float(np.abs(data - data[self._transpose]).max(initial=0.0)) <= tolerance * float(
            np.abs(data).max(initial=0.0)
        )

    def _csr_data(self, a) -> np.ndarray:
        """``a``'s entries in CSR order."""
        if self._order_dev is None:
            return a.data[self._order]
        src = wp.array(np.ascontiguousarray(a.data).reshape(-1), dtype=wp.float64, device="cpu", copy=False)
        out = wp.empty(self._order.size, dtype=wp.float64, device="cpu")
        launch_items(ks.gather_scalars, out.shape[0], [src, per_item(self._order_dev), per_item(out)], "cpu")
        return out.numpy()

    def matrix(self, a: sp.csc_matrix | sp.bsr_matrix, symmetric: bool) -> tuple[sp.csr_matrix, int]:
        """PARDISO's matrix for ``a`` (scalar CSC, or 3x3 blocks with sorted columns) and its
        type (``pardiso_matrix``), on the kept pattern."""
        if not self._same_structure(a):
            self._learn(a)
        if symmetric and not self._diag.any():
            return pardiso_matrix(a, symmetric)
        data = self._csr_data(a)
        nonzero = (data != 0.0) | self._diag
        needed = self._upper & nonzero if symmetric else nonzero
        kept = self._kept
        if kept is None or self._kept_symmetric != symmetric:
            kept = needed
        elif (needed & ~kept).any():
            union = kept | needed
            kept = union if (union & ~needed).sum() <= self.slack * needed.sum() else needed
        elif not self._stale:
            kept = None  # the pattern stays
        if kept is not None:
            if symmetric and np.bincount(self._rows[kept & self._diag], minlength=a.shape[0]).min() == 0:
                return pardiso_matrix(a, symmetric)  # a row without its diagonal slot
            self._kept, self._kept_symmetric, self._stale = kept, symmetric, False
            self._sel = np.flatnonzero(kept)
            self._indptr = np.concatenate([[0], np.cumsum(np.bincount(self._rows[self._sel], minlength=a.shape[0]))])
            self._indices = self._cols[self._sel]
        m = sp.csr_matrix((data[self._sel], self._indices, self._indptr), shape=a.shape)
        return m, SYMMETRIC_INDEFINITE if symmetric else NONSYMMETRIC


def _is_blocks(a) -> bool:
    return sp.issparse(a) and a.format == "bsr" and a.blocksize == (3, 3)
