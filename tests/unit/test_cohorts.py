"""Cohort files and the distal wrench."""

import numpy as np
import pytest

from warpknee.gait.cohort import BUILTIN, COLUMNS, CohortError, load_cohort
from warpknee.gait.wrench import distal_wrench
from warpknee.model.jcs import KNEE_RIGHT


@pytest.mark.parametrize("name", BUILTIN)
def test_builtin_cohorts_round_trip(name, tmp_path):
    c = load_cohort(name)
    assert c.origin and c.body_weight_N > 500
    path = tmp_path / f"{name}.csv"
    c.save(path)
    again = load_cohort(path)
    assert again.instants == c.instants and again.body_weight_N == c.body_weight_N and again.origin == c.origin


def test_cohort_contents():
    normal = load_cohort("normal")
    assert sorted(normal.instants) == [0, 5, 25, 50, 75, 100]
    assert normal.instant(25).knee_flexion_moment_Nm == 34
    oa = load_cohort("severe-oa")
    assert oa.instant(25).knee_flexion_deg == 10 and oa.instant(25).grf_vertical_BW == 1.10
    trial = load_cohort("lenhart2015-overground17")
    assert len(trial.instants) == 21
    with pytest.raises(KeyError, match="no instant at 12"):
        trial.instant(12)


def _write(tmp_path, text):
    p = tmp_path / "c.csv"
    p.write_text(text)
    return p


def _good_lines():
    return load_cohort("normal").to_csv().splitlines()


@pytest.mark.parametrize(
    "edit,message",
    [
        (lambda ls: ls[:-1] + [ls[-1].replace(",38.0,", ",abc,", 1)], "is not a number"),
        (lambda ls: ls[:-1] + [ls[-1].replace(",38.0,", ",4000.0,", 1)], "outside"),
        (lambda ls: ls + [ls[-1]], "appears twice"),
        (lambda ls: [ln.replace("grf_lateral_BW", "grf_side") for ln in ls], "missing column"),
        (lambda ls: [ln.replace("body_weight_N: 606.6", "body_weight_N: -1") for ln in ls], "body_weight_N"),
        (lambda ls: [ln.replace("side: right", "side: middle") for ln in ls], "must be right or left"),
        # a weight in the wrong units, and a weight that is not the mass's
        (
            lambda ls: [ln.replace("body_weight_N: 606.6", "body_weight_N: 1e9") for ln in ls],
            r"1e\+09 is outside 100\.\.3000",
        ),
        (
            lambda ls: [ln.replace("mass_kg: 61.9", "mass_kg: 61900") for ln in ls],
            r"mass_kg' = 61900 is outside 10\.\.300",
        ),
        (
            lambda ls: [ln.replace("body_weight_N: 606.6", "body_weight_N: 800") for ln in ls],
            r"'body_weight_N' = 800 does not match 'mass_kg' = 61.9 \(their weight is 607\.2 N",
        ),
        # a header and no rows; a row with a value too many, one with one too few
        (lambda ls: [ln for ln in ls if ln.startswith("#") or ln.startswith("stance_pct")], "no data rows"),
        (lambda ls: ls[:-1] + [ls[-1] + ",1.0"], r"row 6 has 19 values where the header names 18 columns"),
        (lambda ls: ls[:-1] + [ls[-1].rsplit(",", 1)[0]], r"row 6 has 17 values where the header names 18 columns"),
    ],
)
def test_bad_cohort_files_are_rejected(tmp_path, edit, message):
    path = _write(tmp_path, "\n".join(edit(_good_lines())) + "\n")
    with pytest.raises(CohortError, match=message) as info:
        load_cohort(path)
    assert str(path) in str(info.value)


def test_columns_documented():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "cohorts.md").read_text()
    assert all(c in doc for c in COLUMNS)


@pytest.mark.parametrize("name", ["normal", "severe-oa", "lenhart2015-overground17"])
def test_distal_wrench_reproduces_force_and_moment(name):
    c = load_cohort(name)
    for ins in c.instants.values():
        w = distal_wrench(ins, c.body_weight_N)
        p = w.line_point_mm * 1e-3
        assert np.cross(p, w.force_N) + w.free_couple_Nm == pytest.approx(w.moment_Nm, abs=1e-12)
        assert w.residual_Nm < 1e-12
        assert np.linalg.norm(w.force_N) == pytest.approx(
            np.linalg.norm(np.array(ins.grf_BW) * c.body_weight_N - [0.0, 29.78 + 7.98, 0.0]), rel=1e-12
        )
        assert abs(np.dot(p, w.force_N)) < 1e-12 * max(1.0, np.linalg.norm(w.force_N))  # closest point
        assert KNEE_RIGHT.moments_from_vector(w.moment_Nm, ins.pose.r_knee) == pytest.approx(ins.knee_moment)


def test_a_spreadsheet_cohort_file_with_a_byte_order_mark_is_read(tmp_path):
    """Spreadsheets write UTF-8 with a byte-order mark; it is not part of the first column's name."""
    p = tmp_path / "bom.csv"
    p.write_bytes(b"\xef\xbb\xbf" + load_cohort("normal").to_csv().encode())
    assert load_cohort(p).instants == load_cohort("normal").instants


def test_unreadable_cohort_paths_are_named(tmp_path):
    latin = tmp_path / "latin1.csv"
    latin.write_bytes(load_cohort("normal").to_csv().replace("normal", "n\u00f6rmal").encode("latin-1"))
    with pytest.raises(CohortError, match=r"latin1\.csv: not UTF-8 text \(byte \d+ is 0xf6\)"):
        load_cohort(latin)
    with pytest.raises(CohortError, match=r"not a file"):
        load_cohort(tmp_path)


def test_a_left_limbs_cohort_reads_with_its_side(tmp_path):
    lines = [ln.replace("side: right", "side: left") for ln in _good_lines()]
    left = load_cohort(_write(tmp_path, "\n".join(lines)))
    assert left.side == "left" and left.instants == load_cohort("normal").instants
