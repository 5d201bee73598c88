"""Block patterns and gather maps: a pattern grown by contact keeps every gather map exact."""

import numpy as np
import pytest

from warpknee.fe.assembly import GatherAssembler
from warpknee.fe.sparsity import expand_contributions, pattern_from_keys, pattern_keys, union_sorted
from warpknee.geometry.generators import box_mesh


def test_gather_maps_moved_to_a_grown_pattern_equal_maps_built_on_it():
    """Hexahedra of a block, some of their nodes tied to a rigid body (so local blocks feed
    body rows through the slave maps), gathered into their own pattern and then moved onto a
    pattern grown by random extra blocks (as contact grows it): offsets, slots and slave maps
    equal those of a gather built on the grown pattern from scratch, and no extra block gets a
    contribution."""
    mesh = box_mesh((3.0, 2.0, 1.0), (3, 2, 2))
    n_mesh = mesh.n_nodes
    slave_of = np.full(n_mesh + 2, -1)
    slave_of[np.flatnonzero(np.isclose(mesh.points[:, 2], 1.0))] = 0  # the top face rides body 0
    n = n_mesh + 2  # the body's translation and rotation nodes
    contrib = expand_contributions(mesh.hexes, slave_of, n_mesh, n_mesh + 1)
    keys = pattern_keys(n, [contrib])
    small = pattern_from_keys(n, keys)
    rng = np.random.default_rng(3)
    extra = np.unique(rng.integers(0, n, 40) * n + rng.integers(0, n, 40))
    grown = pattern_from_keys(n, np.union1d(keys, extra))
    assert grown.n_blocks > small.n_blocks

    moved = GatherAssembler(small, mesh.hexes, contrib, "cpu")
    moved.move_to(grown)
    fresh = GatherAssembler(grown, mesh.hexes, contrib, "cpu")
    assert moved.n_blocks == fresh.n_blocks == grown.n_blocks
    for name in ("block_offsets", "block_slots", "block_left", "block_right"):
        assert np.array_equal(getattr(moved, name).numpy(), getattr(fresh, name).numpy()), name
    counts = np.diff(moved.block_offsets.numpy())
    new_blocks = ~np.isin(grown.keys(), keys)
    assert new_blocks.any() and not counts[new_blocks].any()


def test_adding_a_family_to_its_blocks_alone_equals_the_launch_over_every_block():
    """A family that touches few blocks of a grown pattern (as a ligament or contact does),
    some nodes tied to a rigid body with random maps: added to a matrix holding other values
    (``blocks(add=True)``, a launch over its blocks alone), every block equals the launch over
    every block of the pattern bit for bit, and blocks it does not touch keep their values."""
    import warp as wp
    from warpknee.kernels import sparse as ks

    from warpknee.fe.matrix import BlockMatrix

    mesh = box_mesh((3.0, 2.0, 1.0), (3, 2, 2))
    n_mesh = mesh.n_nodes
    slave_of = np.full(n_mesh + 2, -1)
    slave_of[np.flatnonzero(np.isclose(mesh.points[:, 2], 1.0))] = 0
    n = n_mesh + 2
    family = mesh.hexes[:2]  # two of the twelve hexahedra
    contrib = expand_contributions(family, slave_of, n_mesh, n_mesh + 1)
    everything = expand_contributions(mesh.hexes, slave_of, n_mesh, n_mesh + 1)
    pattern = pattern_from_keys(n, pattern_keys(n, [everything]))
    gather = GatherAssembler(pattern_from_keys(n, pattern_keys(n, [contrib])), family, contrib, "cpu")
    gather.move_to(pattern)
    assert 0 < gather.touched.shape[0] < pattern.n_blocks
    rng = np.random.default_rng(7)
    local = wp.array(rng.normal(size=(len(family) * 64, 3, 3)), dtype=wp.mat33d)
    left = wp.array(rng.normal(size=(n, 3, 3)), dtype=wp.mat33d)
    right = wp.array(rng.normal(size=(n, 3, 3)), dtype=wp.mat33d)
    start = rng.normal(size=(pattern.n_blocks, 3, 3))
    matrix = BlockMatrix(pattern, "cpu")
    matrix.values.assign(start)
    gather.blocks(local, matrix, left, right, add=True)
    expected = wp.array(start, dtype=wp.mat33d)
    inputs = [local.flatten(), gather.block_offsets, gather.block_slots, gather.block_left, gather.block_right]
    wp.launch(ks.gather_blocks_transformed, dim=pattern.n_blocks, inputs=[*inputs, left, right, 1, expected])
    added = matrix.values.numpy()
    assert np.array_equal(added, expected.numpy())
    untouched = np.ones(pattern.n_blocks, dtype=bool)
    untouched[gather.touched.numpy()] = False
    assert untouched.any() and np.array_equal(added[untouched], start[untouched])
    assert not np.array_equal(added[~untouched], start[~untouched])


def test_moving_a_gather_map_to_a_pattern_without_its_blocks_is_refused():
    mesh = box_mesh((1.0, 1.0, 1.0), (2, 1, 1))
    contrib = expand_contributions(mesh.hexes)
    keys = pattern_keys(mesh.n_nodes, [contrib])
    gather = GatherAssembler(pattern_from_keys(mesh.n_nodes, keys), mesh.hexes, contrib, "cpu")
    with pytest.raises(ValueError, match="every block of the old one"):
        gather.move_to(pattern_from_keys(mesh.n_nodes, keys[:-3]))


@pytest.mark.parametrize("n_new", [0, 1, 500])
def test_union_of_sorted_keys_equals_numpys_union(n_new):
    rng = np.random.default_rng(n_new)
    fixed = np.unique(rng.integers(0, 10**9, 20_000))
    # new keys: some already present, some before the first and after the last fixed key
    extra = np.unique(
        np.concatenate(
            [
                rng.integers(0, 10**9, n_new),
                fixed[:: max(1, 20_000 // (n_new + 1))][:n_new],
                [0, 10**9 + 5][: min(2, n_new)],
            ]
        ).astype(np.int64)
    )
    merged = union_sorted(fixed, extra)
    np.testing.assert_array_equal(merged, np.union1d(fixed, extra))
    np.testing.assert_array_equal(union_sorted(extra, np.zeros(0, np.int64)), extra)
    np.testing.assert_array_equal(union_sorted(np.zeros(0, np.int64), extra), extra)


def test_cached_csc_copy_equals_scipys_conversion_after_values_change():
    from warpknee.fe.matrix import BlockMatrix

    rng = np.random.default_rng(3)
    n = 400
    keys = np.unique(np.concatenate([rng.integers(0, n * n, 5000), np.arange(n) * (n + 1)]))
    matrix = BlockMatrix(pattern_from_keys(n, keys), "cpu")
    for _ in range(2):  # the second copy reuses the map made by the first
        values = rng.standard_normal((len(keys), 3, 3))
        values[::7] = 0.0  # open contact cells: zero blocks stay in the pattern
        matrix.values.assign(values)
        expected = matrix.to_scipy().tocsc()
        got = matrix.to_scipy_csc()
        assert got.shape == expected.shape and got.has_sorted_indices
        assert abs(got - expected).max() == 0.0
