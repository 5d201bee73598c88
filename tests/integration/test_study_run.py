"""A study file of two cases on the reduced knee, run through both executors: worker processes
and a Dask cluster (a LocalCluster of two workers). The same numbers either way (to the solvers'
tolerances); a finished case is never solved again; a folder holding a case of other settings is
refused before anything is solved."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from warpknee.studies.cases import CaseMismatchError
from warpknee.studies.study_file import read_study
from warpknee.studies.study_run import run_study_file

STUDY = """
[study]
name = "two"
title = "The reduced knee, intact and with softer cartilage"

[base]
model = "reduced"
instants = [5]

[[case]]
name = "intact"

[[case]]
name = "softer cartilage"
tissues = { cartilage_E_scale = 0.5 }
"""


@pytest.fixture(scope="module")
def study_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("study") / "two.toml"
    path.write_text(STUDY)
    return path


@pytest.fixture(scope="module")
def by_processes(study_file) -> tuple[Path, dict]:
    out = study_file.parent / "processes"
    lines: list[str] = []
    return out, run_study_file(study_file, out, jobs=2, progress=lines.append)


def _rows(out: Path) -> list[dict]:
    return json.loads((out / "comparison.json").read_text())["rows"]


def test_two_cases_over_processes_write_the_comparison(by_processes):
    out, summary = by_processes
    assert summary["meta"]["executor"] == "processes"
    assert [c["name"] for c in summary["cases"]] == ["intact", "softer cartilage"]
    assert all(c["converged"] == [5.0] for c in summary["cases"])
    rows = _rows(out)
    assert [(r["case"], r["stance_pct"]) for r in rows] == [("intact", 5.0), ("softer cartilage", 5.0)]
    intact, softer = rows
    # each case is its own stance run, in its own folder, with its own knee
    for case in ("intact", "softer_cartilage"):
        meta = json.loads((out / "cases" / case / "summary.json").read_text())["meta"]
        assert meta["model"] == "reduced"
    tissues = json.loads((out / "cases" / "softer_cartilage" / "summary.json").read_text())["meta"]["tissues"]
    assert tissues == {"cartilage_E_scale": 0.5}
    # the same gait, another knee: softer cartilage spreads the load and lowers the peak
    assert softer["tf_medial area_mm2"] > intact["tf_medial area_mm2"]
    assert softer["tf_medial peak_MPa"] < intact["tf_medial peak_MPa"]
    for r in rows:
        assert r["tf total_N"] == pytest.approx(r["tf_medial force_N"] + r["tf_lateral force_N"])
        assert r["group medial hamstrings_N"] == pytest.approx(r["muscle SM_N"] + r["muscle ST_N"])
    figure = Path(summary["comparison"]["figure"])
    assert figure == out / "figures" / "comparison.png" and figure.read_bytes()[:4] == b"\x89PNG"
    # the cases' maps side by side at the instant, from their fields files
    maps = summary["comparison"]["maps"]
    assert sorted(maps) == ["femoral_strain_005.0", "plateau_pressure_005.0", "tibial_strain_005.0"]
    assert all(Path(p).read_bytes()[:4] == b"\x89PNG" for p in maps.values())
    # the softer case less the intact one, column by column
    (difference,) = json.loads((out / "comparison.json").read_text())["differences"]["rows"]
    assert (difference["case"], difference["compare_to"], difference["converged"]) == (
        "softer cartilage",
        "intact",
        True,
    )
    for key in ("tf_medial area_mm2", "tf_medial peak_MPa", "ligament ACL-am_N"):
        assert difference[key] == pytest.approx(softer[key] - intact[key])
    assert (out / "differences.csv").read_text().splitlines()[0].startswith("case,compare_to,stance_pct,converged,")
    header = (out / "comparison.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["case", "stance_pct", "converged"] and "ligament ACL-am_N" in header


def test_the_same_cases_on_a_dask_cluster_give_the_same_numbers(study_file, by_processes):
    distributed = pytest.importorskip("distributed")
    out = study_file.parent / "dask"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        summary = run_study_file(study_file, out, scheduler=cluster.scheduler_address, progress=lambda _: None)
    assert summary["meta"]["executor"] == "dask" and all(c["converged"] == [5.0] for c in summary["cases"])
    for a, b in zip(_rows(by_processes[0]), _rows(out), strict=True):
        assert a.keys() == b.keys()
        for key, value in a.items():
            if isinstance(value, float):
                # to the solvers' tolerances: the workers sum in other orders over other threads
                assert b[key] == pytest.approx(value, rel=1e-4, abs=1e-4), key
            else:
                assert b[key] == value, key


def test_a_finished_case_is_kept_and_a_changed_one_refused(study_file, by_processes, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(by_processes[0], out)
    records = sorted(out.glob("cases/*/instants/stance_005.0.json"))
    written = [p.stat().st_mtime_ns for p in records]
    lines: list[str] = []
    pending_seen: list[list[str]] = []

    def progress(line: str) -> None:
        lines.append(line)
        if line.startswith("case softer cartilage:"):  # the study as written when the first case ended
            partial = json.loads((out / "summary.json").read_text())
            pending_seen.append(partial["meta"]["pending"])
            assert [r["case"] for r in _rows(out)] == ["intact"]

    import warpknee as wk

    again = wk.run_study(str(study_file), out=out, progress=progress)  # the Python API's door
    assert pending_seen == [["softer cartilage"]] and again["meta"]["pending"] == []
    assert [c["converged"] for c in again["cases"]] == [[5.0], [5.0]]
    assert _rows(out) == _rows(by_processes[0])
    assert len(records) == 2 and [p.stat().st_mtime_ns for p in records] == written  # nothing solved again
    changed = study_file.parent / "changed.toml"
    changed.write_text(STUDY.replace("cartilage_E_scale = 0.5", "cartilage_E_scale = 0.6"))
    with pytest.raises(
        CaseMismatchError,
        match=r"softer_cartilage: holds case 'softer cartilage' solved with other settings "
        r"\(configuration.tissues.cartilage_E_scale 0.5 \(here 0.6\)\)",
    ):
        run_study_file(read_study(changed), out, progress=lines.append)


def test_warpknee_report_draws_a_study_again_without_solving(by_processes, tmp_path, capsys):
    """``warpknee report DIR`` writes the comparison table, its figure and every case's stance
    tables and figures again from the files of the finished run, the same table as the run's."""
    from warpknee.cli import main

    out = tmp_path / "copy"
    shutil.copytree(by_processes[0], out)
    table = (out / "comparison.csv").read_text()
    for p in (
        out / "comparison.csv",
        out / "differences.csv",
        out / "figures" / "comparison.png",
        out / "cases" / "intact" / "tables" / "muscles.csv",
    ):
        p.unlink()
    assert main(["report", str(out)]) == 0
    assert (out / "comparison.csv").read_text() == table
    assert (out / "figures" / "comparison.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "differences.csv").is_file()
    assert (out / "cases" / "intact" / "tables" / "muscles.csv").is_file()
    assert "comparison_figure" in capsys.readouterr().out
    assert main(["report", str(tmp_path)]) == 2  # nothing finished there: an error, not a guess
    assert "no summary.json or validation.json" in capsys.readouterr().err
