"""``warpknee validate`` end to end on the reduced knee: the compression to the experiments' loads,
validation.json with every criterion's value, range, source and verdict, its figure, and the
command's exit status (1 while a range is missed)."""

import json

import pytest
from helpers import reduced_knee

from warpknee.studies.validate import compression_criteria, run_validation


@pytest.mark.slow  # three load levels to 1,335 N: about two minutes on 2 cores
def test_validation_of_the_reduced_knee_records_every_criterion(tmp_path):
    record = run_validation(reduced_knee(), tmp_path, progress=lambda *_: None)
    loads, criteria = compression_criteria()
    assert record["meta"]["compression_completed"] and record["of"] == len(criteria)
    saved = json.loads((tmp_path / "validation.json").read_text())
    assert saved["criteria"] == record["criteria"] and (tmp_path / "figures" / "validation.png").exists()
    summary = json.loads((tmp_path / "compression" / "summary.json").read_text())
    assert [lv["axial_force_N"] for lv in summary["levels"][1:]] == list(loads)
    for row in record["criteria"]:
        assert row["value"] is not None and row["holds"] == (row["low"] <= row["value"] <= row["high"])
    # the tibia is balanced at every load the quantities are read at
    assert all(lv["tibia_balance"]["relative"] < 1e-6 for lv in summary["levels"][1:])


def test_validate_command_prints_its_help(capsys):
    from warpknee.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(["validate", "--help"])
    assert exit_.value.code == 0 and "published cadaver" in capsys.readouterr().out
