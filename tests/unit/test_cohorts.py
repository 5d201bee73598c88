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
        (lambda ls: [ln.replace("side: right", "side: left") for ln in ls], "only right limbs"),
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
