"""Block sparsity patterns and the gather maps that assemble local tensors into them.

The pattern is built once from connectivity (numpy, host) and reused for every Newton step:
only values change. Each family of local tensors (hexahedra, pressure faces, springs) gets a
gather map listing, for every global block, the local blocks that sum into it, and for nodes
tied to rigid bodies the maps that carry them to the bodies' degrees of freedom.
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


@dataclass(frozen=True)
class Contributions:
    """Local blocks routed to global blocks: destination (row, col), local slot, and the slave
    node whose map multiplies from the left / right (-1: none)."""

    rows: np.ndarray
    cols: np.ndarray
    slots: np.ndarray
    left: np.ndarray
    right: np.ndarray


def expand_contributions(conn: np.ndarray, slave_of: np.ndarray | None = None, t_base: int = 0, r_base: int = 0):
    """Route the local blocks [cell, a*k + b] of a family to global blocks.

    A node tied to rigid body b (slave_of[node] = b) is replaced by that body's translation node
    (t_base + b, identity map) and rotation node (r_base + b, map of the slave), so one local
    block can feed up to four global blocks.
    """
    m, k = conn.shape
    rows = np.repeat(conn, k, axis=1).ravel().astype(np.int64)
    cols = np.tile(conn, (1, k)).ravel().astype(np.int64)
    slots = np.arange(m * k * k, dtype=np.int64)
    none = np.full(rows.shape, -1, dtype=np.int64)
    if slave_of is None or not np.any(slave_of[np.unique(conn)] >= 0):
        return Contributions(rows, cols, slots, none, none)
    rb, cb = slave_of[rows], slave_of[cols]
    rs, cs = rb >= 0, cb >= 0
    prow = np.where(rs, t_base + rb, rows)
    pcol = np.where(cs, t_base + cb, cols)
    both = rs & cs
    parts = [
        (prow, pcol, slots, none, none),
        (prow[cs], r_base + cb[cs], slots[cs], none[cs], cols[cs]),
        (r_base + rb[rs], pcol[rs], slots[rs], rows[rs], none[rs]),
        (r_base + rb[both], r_base + cb[both], slots[both], rows[both], cols[both]),
    ]
    return Contributions(*(np.concatenate([p[i] for p in parts]) for i in range(5)))


def pattern_keys(n_nodes: int, families: list[Contributions]) -> np.ndarray:
    """Sorted unique block keys (row * n_nodes + col) of the contributions plus every diagonal
    block (constrained and slave rows keep an identity there)."""
    diag = np.arange(n_nodes, dtype=np.int64) * (n_nodes + 1)
    return np.unique(np.concatenate([f.rows * n_nodes + f.cols for f in families] + [diag]))


def build_pattern(n_nodes: int, families: list[Contributions]) -> BlockPattern:
    """Union pattern of all contributions plus every diagonal block."""
    return pattern_from_keys(n_nodes, pattern_keys(n_nodes, families))


def union_sorted(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Sorted unique union of two sorted unique key arrays. ``a`` is the large one (the fixed
    families' blocks) and ``b`` the few a contact search adds: merging by binary search and one
    insertion pass costs O(len(a) + len(b) log len(a)), where np.union1d sorts everything again."""
    if len(b) == 0:
        return a.copy()
    if len(a) == 0:
        return b.copy()
    pos = np.searchsorted(a, b)
    new = b[(pos == len(a)) | (a[np.minimum(pos, len(a) - 1)] != b)]
    return np.insert(a, np.searchsorted(a, new), new)


def pattern_from_keys(n_nodes: int, keys: np.ndarray) -> BlockPattern:
    """The pattern of sorted unique block keys."""
    rows = (keys // n_nodes).astype(np.int32)
    cols = (keys % n_nodes).astype(np.int32)
    offsets = np.zeros(n_nodes + 1, dtype=np.int32)
    np.cumsum(np.bincount(rows, minlength=n_nodes), out=offsets[1:])
    return BlockPattern(n_nodes, offsets, cols, rows)


@dataclass(frozen=True)
class BlockGatherMap:
    """Contributions sorted by destination block, with their slots and maps."""

    offsets: np.ndarray
    slots: np.ndarray
    left: np.ndarray
    right: np.ndarray


def block_gather_map(pattern: BlockPattern, contrib: Contributions) -> BlockGatherMap:
    dest = np.searchsorted(pattern.keys(), contrib.rows * pattern.n_nodes + contrib.cols)
    g = _gather(dest.astype(np.int64), pattern.n_blocks)
    order = g.slots
    return BlockGatherMap(
        g.offsets,
        contrib.slots[order].astype(np.int32),
        contrib.left[order].astype(np.int32),
        contrib.right[order].astype(np.int32),
    )


def node_gather_map(n_nodes: int, conn: np.ndarray) -> GatherMap:
    """Map local vectors [cell, a] (flat) to nodes."""
    return _gather(conn.ravel().astype(np.int64), n_nodes)
