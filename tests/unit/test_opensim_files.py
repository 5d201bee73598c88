"""OpenSim Storage files and cohorts from OpenSim trials (docs/cohorts.md, "From OpenSim files")."""

from __future__ import annotations

import csv
import math
import re
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from warpknee.cli import main
from warpknee.gait import load_cohort
from warpknee.gait.opensim_trial import TrialError, cohort_from_opensim, model_mass_kg
from warpknee.gait.storage import StorageError, format_storage, read_storage
from warpknee.model.bodies import CARDAN

TRIAL = Path(__file__).resolve().parents[1] / "data" / "opensim" / "lenhart2015_overground17"
FILES = {
    "ik": TRIAL / "overground_17_ik.mot",
    "inverse_dynamics": TRIAL / "overground_17_id.sto",
    "grf": TRIAL / "overground_17_grf.mot",
}
OPTIONS = {"external_loads": TRIAL / "overground_17_ext_loads.xml", "knee_secondary": TRIAL / "walking_values.sto"}
ANGLES = ("hip_flex", "hip_add", "hip_rot", "knee_flex", "knee_add", "knee_rot", "ankle_flex")


def _trial(**changes):
    kwargs = {**FILES, **OPTIONS, "mass_kg": 62.0, **changes}
    return cohort_from_opensim(kwargs.pop("ik"), kwargs.pop("inverse_dynamics"), kwargs.pop("grf"), **kwargs)


def test_a_storage_table_reads_back_exactly(tmp_path):
    rng = np.random.default_rng(3)
    rows = np.column_stack([np.linspace(0.0, 1.0, 7), rng.normal(size=(7, 3)) * 1e3]).tolist()
    path = tmp_path / "t.sto"
    path.write_text(format_storage("forces", ["time", "a", "b_N", "c"], rows))
    table = read_storage(path)
    assert table.name == "forces" and table.columns == ["time", "a", "b_N", "c"] and not table.in_degrees
    assert np.array_equal(table.data, np.asarray(rows)) and table.header["version"] == "1"
    assert table.at("a", 0.5) == rows[3][1]  # a sample's time
    assert table.at("c", 1.0 / 12.0) == pytest.approx(0.5 * (rows[0][3] + rows[1][3]), rel=1e-12)


def test_the_storage_reader_takes_headers_without_equals_signs():
    table = read_storage(FILES["grf"])  # "nRows 5150" as the trial's own motion file writes it
    assert table.header["nRows"] == str(len(table.time)) and table.columns[1] == "ground_force_2_vx"


@pytest.mark.parametrize(
    "text,message",
    [
        ("x\nversion=1\ntime\ta\n0\t1\n", "no 'endheader'"),
        ("x\nendheader\ntime\ta\n0\t1\n0.1\tabc\n", r"line 5, column a = 'abc' is not a number"),
        ("x\nendheader\ntime\ta\n0\t1\t2\n", "line 4 has 3 values where 2 columns"),
        ("x\nendheader\ntime\ta\n0.2\t1\n0.1\t2\n", "time does not increase"),
        ("x\nendheader\ntime\ta\ta\n0\t1\t2\n", "column.s. a appear twice"),
        ("x\nendheader\nframe\ta\n0\t1\n", "the first column is 'frame', not 'time'"),
        ("x\nendheader\ntime\ta\n", "no rows of data"),
    ],
)
def test_a_bad_storage_file_is_named_with_its_line(tmp_path, text, message):
    path = tmp_path / "bad.sto"
    path.write_text(text)
    with pytest.raises(StorageError, match=message) as err:
        read_storage(path)
    assert str(path) in str(err.value)


def test_a_storage_table_reads_in_opensim(tmp_path):
    opensim = pytest.importorskip("opensim")
    # a centre of pressure without contact is NaN, as warpknee's contact table writes it
    rows = [[0.0, 1.5, -2.25], [5.0, 1.75, math.nan], [10.0, 2.0, 1e-7]]
    path = tmp_path / "forces.sto"
    path.write_text(format_storage("forces; time is the % of stance", ["time", "ACL_N", "tf_medial_cop_x_mm"], rows))
    table = opensim.TimeSeriesTable(str(path))
    assert list(table.getColumnLabels()) == ["ACL_N", "tf_medial_cop_x_mm"]
    assert [table.getIndependentColumn()[i] for i in range(3)] == [0.0, 5.0, 10.0]
    got = table.getMatrix().to_numpy()
    assert np.array_equal(got, np.asarray(rows)[:, 1:], equal_nan=True)
    assert np.array_equal(read_storage(path).data, np.asarray(rows), equal_nan=True)


def test_the_lenhart_trial_makes_the_shipped_cohort(tmp_path):
    out = tmp_path / "trial.csv"
    argv = ["cohort", "from-opensim", "--ik", str(FILES["ik"]), "--id", str(FILES["inverse_dynamics"])]
    argv += ["--grf", str(FILES["grf"]), "--external-loads", str(OPTIONS["external_loads"])]
    argv += ["--knee-secondary", str(OPTIONS["knee_secondary"]), "--mass", "62", "--out", str(out)]
    assert main(argv) == 0
    made, shipped = load_cohort(out), load_cohort("lenhart2015-overground17")
    assert made.instants == shipped.instants
    assert made.body_weight_N == shipped.body_weight_N and made.mass_kg == shipped.mass_kg


def _reference_rows():
    with open(TRIAL / "reference_stance_5pct.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_the_conversion_agrees_with_the_trials_independent_conversion():
    """Against the trial's own conversion (reference_stance_5pct.csv, made with OpenSim's tools):
    angles within its rounding to 0.01 deg, moments within its 0.001 N m/kg (0.031 N m at 62 kg),
    the ground reaction, rotated back into the ground frame with the pelvis angles, within its
    0.01 % of body weight."""
    cohort = _trial()
    pelvis = read_storage(FILES["ik"])
    keys = {
        "hip_flex_deg": "hip_flexion_deg",
        "hip_add_deg": "hip_adduction_deg",
        "hip_introt_deg": "hip_internal_deg",
        "knee_flex_deg": "knee_flexion_deg",
        "knee_add_deg(COMAK)": "knee_adduction_deg",
        "knee_introt_deg(COMAK)": "knee_internal_deg",
        "ankle_dorsi_deg": "ankle_dorsiflexion_deg",
    }
    for row in _reference_rows():
        instant = asdict(cohort.instant(float(row["pct_stance"])))
        for ref, ours in keys.items():
            assert abs(instant[ours] - float(row[ref])) <= 0.005 + 1e-9, (row["pct_stance"], ours)
            moment_ref = float(row["ext_" + ref.replace("_deg", "_Nm/kg").replace("(COMAK)", "")]) * 62.0
            moment = ours.replace("_deg", "_moment_Nm")
            assert abs(instant[moment] - moment_ref) <= 0.0005 * 62.0 + 1e-9, (row["pct_stance"], moment)
        t = float(row["time_s"])
        t0, t1 = 1.263, 1.9415
        t = t0 + (t1 - t0) * float(row["pct_stance"]) / 100.0  # the file's time_s is rounded to 0.1 ms
        ang = [math.radians(pelvis.at(c, t)) for c in ("pelvis_tilt", "pelvis_list", "pelvis_rot")]
        grf = np.array([instant["grf_anterior_BW"], instant["grf_vertical_BW"], instant["grf_lateral_BW"]])
        ground = CARDAN.rotation(ang, degrees=False) @ grf * 100.0
        ref = [float(row["GRF_AP_%BW(+ant)"]), float(row["GRF_vert_%BW"]), float(row["GRF_ML_%BW(+lat)"])]
        assert np.abs(ground - ref).max() <= 0.005 + 2e-4, row["pct_stance"]  # + the 6-decimal rounding


def test_the_pelvis_rotation_is_opensims_body_fixed_zxy():
    # OpenSim 4.6 gave this ground-from-pelvis matrix for tilt -6.08, list 3.00, rotation 3.51 deg
    opensim_r = np.array(
        [
            [0.99284903, 0.10577182, 0.0553455],
            [-0.10253216, 0.99301222, -0.05842847],
            [-0.06113884, 0.05233596, 0.99675623],
        ]
    )
    assert np.abs(CARDAN.rotation([-6.08, 3.0, 3.51]) - opensim_r).max() < 1e-8


def _mirror_to_left(src: Path, dst: Path, flip: tuple[str, ...]) -> None:
    """A copy of an OpenSim table with _r columns renamed _l and the named columns negated."""
    lines = src.read_text().splitlines()
    end = next(i for i, line in enumerate(lines) if line.strip() == "endheader")
    labels = [re.sub(r"_r(?=$|_)", "_l", c) for c in lines[end + 1].split("\t")]
    out = lines[: end + 1] + ["\t".join(labels)]
    signs = [-1.0 if c in flip else 1.0 for c in labels]
    for line in lines[end + 2 :]:
        if line.strip():
            out.append("\t".join(repr(s * float(v)) for s, v in zip(signs, line.split(), strict=True)))
    dst.write_text("\n".join(out) + "\n")


def test_a_left_trial_mirrored_from_the_right_gives_the_same_cohort(tmp_path):
    """The right trial reflected through the sagittal plane (ground Z -> -Z: the pelvis's list and
    rotation and the force's Z change sign) and relabelled as the left limb's: the cohort, in its
    anatomical conventions, is the same."""
    _mirror_to_left(FILES["ik"], tmp_path / "ik.mot", ("pelvis_list", "pelvis_rot"))
    _mirror_to_left(FILES["inverse_dynamics"], tmp_path / "id.sto", ())
    _mirror_to_left(OPTIONS["knee_secondary"], tmp_path / "values.sto", ())
    _mirror_to_left(FILES["grf"], tmp_path / "grf.mot", ("ground_force_2_vz",))
    xml = OPTIONS["external_loads"].read_text().replace("calcn_r", "calcn_l")
    (tmp_path / "loads.xml").write_text(xml)
    left = cohort_from_opensim(
        tmp_path / "ik.mot",
        tmp_path / "id.sto",
        tmp_path / "grf.mot",
        mass_kg=62.0,
        external_loads=tmp_path / "loads.xml",
        knee_secondary=tmp_path / "values.sto",
        side="left",
    )
    right = _trial()
    assert left.side == "left" and sorted(left.instants) == sorted(right.instants)
    for pct, instant in right.instants.items():
        a, b = asdict(instant), asdict(left.instants[pct])
        assert all(abs(a[k] - b[k]) <= 1e-6 for k in a), pct
    with pytest.raises(TrialError, match="no ExternalForce acts on the right foot"):
        _trial(external_loads=tmp_path / "loads.xml")


def test_a_cohort_made_in_steps_of_10_percent_and_a_given_stance():
    cohort = _trial(every=10.0, stance=(1.3, 1.9))
    assert sorted(cohort.instants) == [10.0 * k for k in range(11)]
    assert "stance 1.3000-1.9000 s (given)" in cohort.origin


def test_the_mass_comes_from_a_model_file(tmp_path):
    model = tmp_path / "m.osim"
    model.write_text(
        "<OpenSimDocument><Model><BodySet><objects><Body name='a'><mass>40.5</mass></Body>"
        "<Body name='b'><mass>21.5</mass></Body></objects></BodySet></Model></OpenSimDocument>"
    )
    assert model_mass_kg(model) == 62.0


def _without_columns(src: Path, dst: Path, drop: tuple[str, ...]) -> Path:
    table = read_storage(src)
    keep = [i for i, c in enumerate(table.columns) if c not in drop]
    dst.write_text(
        format_storage(table.name, [table.columns[i] for i in keep], table.data[:, keep].tolist(), table.in_degrees)
    )
    return dst


def test_what_a_trial_lacks_is_named(tmp_path):
    # a knee with flexion only: no adduction angle, and no adduction moment from inverse dynamics
    ik = _without_columns(FILES["ik"], tmp_path / "ik.mot", ("knee_add_r", "knee_rot_r"))
    with pytest.raises(TrialError, match=r"ik.mot: no coordinate for knee adduction: looked for knee_add_r"):
        _trial(ik=ik, knee_secondary=None)
    dyn = _without_columns(FILES["inverse_dynamics"], tmp_path / "id.sto", ("knee_add_r_moment",))
    with pytest.raises(TrialError, match=r"id.sto: no generalised force 'knee_add_r_moment' for knee adduction"):
        _trial(inverse_dynamics=dyn)
    pelvis = _without_columns(FILES["ik"], tmp_path / "ik2.mot", ("pelvis_list",))
    with pytest.raises(TrialError, match="no pelvis_list: the pelvis's angles are needed"):
        _trial(ik=pelvis)
    with pytest.raises(TrialError, match="does not divide 100"):
        _trial(every=7.0)
    with pytest.raises(TrialError, match=r"the stance 1.3000-2.5000 s does not lie within the file's 1.2100-2.0000 s"):
        _trial(stance=(1.3, 2.5))
    with pytest.raises(TrialError, match="no whole stance"):
        _trial(threshold_N=5000.0)
    with pytest.raises(TrialError, match="unknown cohort angle"):
        _trial(coordinates={"knee_varus": "knee_add_r"})


def test_a_knee_coordinate_counting_flexion_negative_is_caught():
    with pytest.raises(TrialError, match=r"knee flexion reaches -4\d\.\d deg .* --coordinate knee_flexion=knee_flex_r"):
        _trial(coordinates={"knee_flexion": "-knee_flex_r"})


def test_the_command_names_a_missing_file_and_exits_2(tmp_path, capsys):
    argv = ["cohort", "from-opensim", "--ik", str(tmp_path / "none.mot"), "--id", str(FILES["inverse_dynamics"])]
    argv += ["--grf", str(FILES["grf"]), "--mass", "62", "--out", str(tmp_path / "c.csv")]
    assert main(argv) == 2
    assert f"{tmp_path / 'none.mot'}: no such file" in capsys.readouterr().err
    assert not (tmp_path / "c.csv").exists()
