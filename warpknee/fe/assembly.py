"""Gathering one family of local tensors into global vectors and block matrices."""

from __future__ import annotations

import numpy as np
import warp as wp

from warpknee.fe.launch import launch_items, per_item, per_item_offsets
from warpknee.fe.matrix import BlockMatrix
from warpknee.fe.sparsity import BlockPattern, Contributions, block_gather_map, node_gather_map
from warpknee.kernels import sparse as ks


class GatherAssembler:
    """Fixed gather maps of one family (cells with k nodes) into a pattern."""

    def __init__(self, pattern: BlockPattern, conn: np.ndarray, contrib: Contributions, device: str) -> None:
        bmap = block_gather_map(pattern, contrib)
        nmap = node_gather_map(pattern.n_nodes, conn)
        self.device = device
        self.n_nodes = pattern.n_nodes
        self.n_blocks = pattern.n_blocks
        self._keys = pattern.keys()
        self._offsets = bmap.offsets
        self.block_offsets = wp.array(bmap.offsets, dtype=wp.int32, device=device)
        self._touched_blocks()
        self.block_slots = wp.array(bmap.slots, dtype=wp.int32, device=device)
        self.block_left = wp.array(bmap.left, dtype=wp.int32, device=device)
        self.block_right = wp.array(bmap.right, dtype=wp.int32, device=device)
        self.node_offsets = wp.array(nmap.offsets, dtype=wp.int32, device=device)
        self.node_slots = wp.array(nmap.slots, dtype=wp.int32, device=device)

    def move_to(self, pattern: BlockPattern) -> None:
        """Gather into ``pattern``, a superset of the current one (contact grew it). Its keys
        keep their order, so each block's contributions keep theirs: only the offsets move,
        and the family's contributions need not be sorted again."""
        keys = pattern.keys()
        where = np.searchsorted(keys, self._keys)
        if np.any(keys[np.minimum(where, len(keys) - 1)] != self._keys):
            raise ValueError("the new pattern must hold every block of the old one")
        counts = np.zeros(pattern.n_blocks, dtype=np.int64)
        counts[where] = np.diff(self._offsets)
        offsets = np.zeros(pattern.n_blocks + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets[1:])
        self._keys, self._offsets = keys, offsets.astype(np.int32)
        self.n_blocks = pattern.n_blocks
        self.block_offsets = wp.array(self._offsets, dtype=wp.int32, device=self.device)
        self._touched_blocks()

    def _touched_blocks(self) -> None:
        """The blocks the family contributes to and their contributions' offsets, for adding it
        (``blocks``) by a launch over those blocks alone: a ligament or fibril family touches a
        small share of the pattern, whose every block a launch over all would read and write."""
        offsets = np.asarray(self._offsets, dtype=np.int64)
        touched = np.flatnonzero(np.diff(offsets))
        compact = np.append(offsets[touched], offsets[-1]).astype(np.int32)
        self.touched = wp.array(touched.astype(np.int32), dtype=wp.int32, device=self.device)
        self.touched_offsets = wp.array(compact, dtype=wp.int32, device=self.device)

    def vectors(self, local: wp.array, out: wp.array) -> None:
        """out[n] = sum of the family's local vectors at node n (no rigid reduction)."""
        inputs = [local.flatten(), per_item_offsets(self.node_offsets), self.node_slots, per_item(out)]
        launch_items(ks.gather_vectors, self.n_nodes, inputs, self.device)

    def blocks(self, local: wp.array, matrix: BlockMatrix, left_ops: wp.array, right_ops: wp.array, add: bool) -> None:
        """Reduced blocks T^T K_local T into ``matrix`` (overwrite, or add when ``add``: to the
        blocks the family touches alone)."""
        if add:
            inputs = [
                per_item(self.touched),
                local.flatten(),
                per_item_offsets(self.touched_offsets),
                self.block_slots,
                self.block_left,
                self.block_right,
                left_ops,
                right_ops,
                matrix.values,
            ]
            launch_items(ks.gather_blocks_at, self.touched.shape[0], inputs, self.device)
            return
        inputs = [
            local.flatten(),
            per_item_offsets(self.block_offsets),
            self.block_slots,
            self.block_left,
            self.block_right,
            left_ops,
            right_ops,
            int(add),
            per_item(matrix.values),
        ]
        launch_items(ks.gather_blocks_transformed, self.n_blocks, inputs, self.device)
