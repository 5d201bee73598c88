"""Checkpoint files: arrays and a record round-trip exactly; a file that is not one is a clear
error."""

import numpy as np
import pytest

from warpknee.store.checkpoint import read_checkpoint, write_checkpoint


def test_arrays_and_record_round_trip(tmp_path):
    f = tmp_path / "state.npz"
    rng = np.random.default_rng(3)
    arrays = {"u": rng.normal(size=(7, 3)), "multiplier_0": rng.normal(size=5), "k": np.arange(4)}
    info = {"iteration": {"next": 3, "note": "out of reach"}, "log": [{"step": "muscles 1", "seconds": 1.5}]}
    write_checkpoint(f, arrays, info)
    back, record = read_checkpoint(f)
    assert record == info
    assert set(back) == set(arrays)
    for k, v in arrays.items():
        assert back[k].dtype == v.dtype and np.array_equal(back[k], v)
    # written again, the file is replaced whole, and no temporary file is left beside it
    write_checkpoint(f, {"u": np.zeros(2)}, {"next": 4})
    assert read_checkpoint(f)[1] == {"next": 4}
    assert [p.name for p in tmp_path.iterdir()] == ["state.npz"]


def test_a_file_that_is_not_a_checkpoint_is_named(tmp_path):
    f = tmp_path / "notes.npz"
    f.write_text("not an archive")
    with pytest.raises(ValueError, match="notes.npz: not a readable checkpoint"):
        read_checkpoint(f)
    with pytest.raises(ValueError, match="reserved"):
        write_checkpoint(tmp_path / "x.npz", {"__info__": np.zeros(1)}, {})


def test_identity_differences_name_each_key_with_both_values():
    """Nested records are compared key by key; a key on one side only is "not set" on the other."""
    from warpknee.store.checkpoint import identity_differences

    saved = {"meta": {"study": "compression", "start_from_levels": "first"}, "levels": [20.0, 250.0], "dofs": 9}
    now = {"meta": {"study": "compression"}, "levels": [20.0, 500.0], "dofs": 9}
    assert identity_differences(saved, now) == [
        "levels: [20.0, 250.0] in the checkpoint, [20.0, 500.0] now",
        "meta.start_from_levels: 'first' in the checkpoint, not set now",
    ]
    assert identity_differences(now, now) == []
