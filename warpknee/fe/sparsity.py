"""Block sparsity patterns and the gather maps that assemble local tensors into them.

The pattern is built once from connectivity (numpy, host) and reused for every Newton step:
only values change. Each family of local tensors (hexahedra, pressure faces, ...) gets a
``GatherMap`` listing, for every global block, the local blocks that sum into it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GatherMap:
    """For each destination k, the flat local indices slots[offsets[k]:offsets[k+1]]."""

    offsets: np.ndarray  # int32, n_dest + 1
    slots: np.ndarray  # int32


@dataclass(frozen=True)
class BlockPattern:
    """Square 3x3-block CSR pattern over mesh nodes."""

    n_nodes: int
    offsets: np.ndarray  # int32, n_nodes + 1
    columns: np.ndarray  # int32, n_blocks
    block_rows: np.ndarray  # int32, n_blocks

    @property
    def n_blocks(self) -> int:
        return int(self.columns.shape[0])

    def keys(self) -> np.ndarray:
        return self.block_rows.astype(np.int64) * self.n_nodes + self.columns


def _gather(dest: np.ndarray, n_dest: int) -> GatherMap:
    order = np.argsort(dest, kind="stable").astype(np.int32)
    counts = np.bincount(dest, minlength=n_dest)
    offsets = np.zeros(n_dest + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    if offsets[-1] >= np.iinfo(np.int32).max:
        raise ValueError("too many local contributions for 32-bit gather maps")
    return GatherMap(offsets.astype(np.int32), order)


def _pair_keys(conn: np.ndarray, n_nodes: int) -> np.ndarray:
    k = conn.shape[1]
    rows = np.repeat(conn, k, axis=1).astype(np.int64)  # (m, k*k): a-major
    cols = np.tile(conn, (1, k)).astype(np.int64)
    return (rows * n_nodes + cols).ravel()


def build_pattern(n_nodes: int, families: list[np.ndarray]) -> BlockPattern:
    """Union pattern of all node pairs that share a cell in any family (conn arrays (m, k))."""
    keys = np.unique(np.concatenate([_pair_keys(c, n_nodes) for c in families if len(c)]))
    rows = (keys // n_nodes).astype(np.int32)
    cols = (keys % n_nodes).astype(np.int32)
    counts = np.bincount(rows, minlength=n_nodes)
    if np.any(counts == 0):
        # nodes outside every cell still need a diagonal block (they are constrained or rigid)
        lonely = np.flatnonzero(counts == 0).astype(np.int64)
        keys = np.unique(np.concatenate([keys, lonely * n_nodes + lonely]))
        rows = (keys // n_nodes).astype(np.int32)
        cols = (keys % n_nodes).astype(np.int32)
        counts = np.bincount(rows, minlength=n_nodes)
    offsets = np.zeros(n_nodes + 1, dtype=np.int32)
    np.cumsum(counts, out=offsets[1:])
    return BlockPattern(n_nodes, offsets, cols, rows)


def block_gather_map(pattern: BlockPattern, conn: np.ndarray) -> GatherMap:
    """Map local blocks [cell, a*k + b] (flat) to pattern blocks."""
    dest = np.searchsorted(pattern.keys(), _pair_keys(conn, pattern.n_nodes))
    return _gather(dest.astype(np.int64), pattern.n_blocks)


def node_gather_map(n_nodes: int, conn: np.ndarray) -> GatherMap:
    """Map local vectors [cell, a] (flat) to nodes."""
    return _gather(conn.ravel().astype(np.int64), n_nodes)
