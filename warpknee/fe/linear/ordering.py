"""Fill-reducing orderings for the direct solver.

Nested dissection (METIS, through pymetis) on the graph of the 3x3 blocks: on the refined
knee's tangent (213,012 dofs) SuperLU then fills L + U with 133 million entries against 176
million with its own minimum degree on A^T + A, and factorises 2.8 times faster (20.6 against
57.6 s, one core, other jobs beside it). On the simplified knee's (30,147 dofs) the two are
even (4.0 and 3.6 million entries, 0.26 and 0.27 s).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def metis_available() -> bool:
    try:
        import pymetis  # noqa: F401
    except ImportError:
        return False
    return True


def nested_dissection(a: sp.spmatrix) -> np.ndarray:
    """A permutation of the dofs of ``a`` (3 per node, node-major) that orders the nodes by
    METIS nested dissection of the graph of its blocks (A + A^T, diagonal dropped) and keeps
    each node's three dofs together. Raises ImportError without pymetis."""
    import pymetis

    n = a.shape[0]
    if n % 3:
        raise ValueError(f"nested dissection: {n} rows are not 3 per node")
    coo = a.tocoo()
    nodes = n // 3
    blocks = sp.csr_matrix((np.ones(coo.nnz, dtype=np.int8), (coo.row // 3, coo.col // 3)), shape=(nodes, nodes))
    graph = ((blocks + blocks.T) > 0).tocsr()
    graph.setdiag(False)
    graph.eliminate_zeros()
    adjacency = pymetis.CSRAdjacency(graph.indptr.astype(np.int64), graph.indices.astype(np.int64))
    perm, _ = pymetis.nested_dissection(adjacency)
    perm = np.asarray(perm, dtype=np.int64)
    return (3 * perm[:, None] + np.arange(3)).ravel()
