"""Study files: a base and cases read over it, every override where it belongs, and every
mistake refused before anything is solved, naming the file, the key and the value."""

from __future__ import annotations

from pathlib import Path

import pytest

from warpknee.deck.errors import DeckError
from warpknee.gait.changes import GaitChanges
from warpknee.gait.cohort import CohortError, load_cohort
from warpknee.model.tissues import TissueProperties
from warpknee.studies.study_file import SIX_INSTANTS, Case, read_study

STUDY = """
[study]
name = "oa-small"
title = "Normal against degraded"

[base]
cohort = "normal"
model = "reduced"
instants = [5, 50]
instant = { mode = "local" }

[[case]]
name = "intact"

[[case]]
name = "OA+E+P"
cohort = "severe-oa"
instants = [5]
tissues = { cartilage_E_scale = 0.75, cartilage_fibril_scale = 0.75, cartilage_nu = 0.45 }
optimization = { pcsa_scale = { SO = 0.8 } }

[[case]]
name = "adduction +1.5"
gait = { offsets = { knee_adduction_deg = 1.5 }, scales = { knee_adduction_moment_Nm = 1.5 } }
instant = { adduction = "prescribed" }
"""


def _write(tmp_path: Path, text: str, name: str = "study.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_cases_take_the_base_and_their_own_overrides(tmp_path):
    study = read_study(_write(tmp_path, STUDY))
    assert (study.name, study.title) == ("oa-small", "Normal against degraded")
    intact, oa, adduction = study.cases
    assert (intact.cohort, intact.model, intact.instants) == ("normal", "reduced", (5.0, 50.0))
    assert all(c.configuration["instant"].mode == "local" for c in study.cases)  # the base's
    assert oa.cohort == "severe-oa" and oa.instants == (5.0,)
    assert oa.configuration["tissues"] == TissueProperties(
        cartilage_E_scale=0.75, cartilage_fibril_scale=0.75, cartilage_nu=0.45
    )
    assert oa.configuration["optimization"].pcsa_scale == {"SO": 0.8}
    assert intact.configuration["tissues"] == TissueProperties() and not intact.gait
    assert adduction.gait == GaitChanges({"knee_adduction_deg": 1.5}, {"knee_adduction_moment_Nm": 1.5})
    assert [c.folder_name for c in study.cases] == ["intact", "OA+E+P", "adduction_+1.5"]
    # a case travels to a worker as plain values and comes back the same
    for case in study.cases:
        again = Case.from_dict(case.to_dict())
        assert again.to_dict() == case.to_dict() and again.identity() == case.identity()
    # what the results depend on: the tissues and the gait, not which instants are asked for
    assert intact.identity() != oa.identity() and intact.identity() != adduction.identity()
    fewer = Case.from_dict({**intact.to_dict(), "instants": [5.0]})
    assert fewer.identity() == intact.identity()


def test_gait_changes_act_on_every_instant_and_rename_the_cohort():
    normal = load_cohort("normal")
    changed = GaitChanges({"knee_adduction_deg": 1.5}, {"knee_adduction_moment_Nm": 0.5}).apply(normal)
    assert changed.name == "normal, knee_adduction_moment_Nm x 0.5, knee_adduction_deg +1.5"
    for pct, instant in normal.instants.items():
        after = changed.instant(pct)
        assert after.knee_adduction_deg == pytest.approx(instant.knee_adduction_deg + 1.5)
        assert after.knee_adduction_moment_Nm == pytest.approx(0.5 * instant.knee_adduction_moment_Nm)
        assert after.knee_flexion_deg == instant.knee_flexion_deg and after.grf_BW == instant.grf_BW
    assert GaitChanges().apply(normal) is normal
    with pytest.raises(CohortError, match="'knee_varus_deg' is not a gait column"):
        GaitChanges({"knee_varus_deg": 1.0})


def test_a_cohort_file_is_read_relative_to_the_study_and_by_its_contents(tmp_path):
    (tmp_path / "gait").mkdir()
    (tmp_path / "gait" / "mine.csv").write_text(load_cohort("normal").to_csv())
    study = read_study(
        _write(tmp_path, '[base]\nmodel = "reduced"\n[[case]]\nname = "mine"\ncohort = "gait/mine.csv"\n')
    )
    case = study.cases[0]
    assert Path(case.cohort) == (tmp_path / "gait" / "mine.csv").resolve() and case.instants == SIX_INSTANTS
    before = case.identity()
    (tmp_path / "gait" / "mine.csv").write_text(load_cohort("severe-oa").to_csv().replace("severe-oa", "normal"))
    assert case.identity() != before  # the same path with other gait data is another case


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ('[base]\nmodel = "reduced"\n', "case = None: a study needs at least one [[case]]"),
        (
            '[[case]]\nname = "a"\ntissue = { cartilage_E_scale = 0.7 }\n',
            "case[0].tissue = {'cartilage_E_scale': 0.7}: unknown key",
        ),
        ('[[case]]\nname = "a"\ntissues = { cartilage_E_scale = -1.0 }\n', "case[0].tissues.cartilage_E_scale = -1.0"),
        (
            '[[case]]\nname = "a"\nmodel = "coarse"\n',
            "case[0].model = 'coarse': expected one of simplified, refined, reduced",
        ),
        (
            '[[case]]\nname = "a"\ninstants = [5, 33]\n',
            "case[0].instants = [5, 33]: cohort normal has no instant at 33 % stance",
        ),
        ('[[case]]\nname = "a"\ncohort = "nobody.csv"\n', "case[0].cohort = 'nobody.csv':"),
        ('[[case]]\nname = "a"\n[[case]]\nname = "a"\n', "case[1].name = 'a': two cases of this name"),
        ('[[case]]\nname = "a b"\n[[case]]\nname = "a_b"\n', "case[1].name = 'a_b': its folder 'a_b' is case 'a b''s"),
        ('[[case]]\nname = "a"\nstart_from = "b"\n', "case[0].start_from = 'b': not another case (a)"),
        (
            '[[case]]\nname = "a"\n[[case]]\nname = "b"\nstart_from = "a"\n',
            "case[1].start_from = 'a': a case of the same model (start from another mesh)",
        ),
        (
            '[[case]]\nname = "a"\ngait = { offsets = { knee_varus_deg = 1.0 } }\n',
            "case[0].gait = {'offsets': {'knee_varus_deg': 1.0}}: gait offsets: 'knee_varus_deg' is not a gait column",
        ),
        ('[[case]]\nname = "a"\ngait = { offsets = { knee_adduction_deg = "x" } }\n', "expected a finite number"),
        ("[[case]\n", "(syntax)"),
        ('[base]\ncompare_to = "b"\n[[case]]\nname = "a"\n', "base.compare_to = 'b': 'b' is not a case (a)"),
        ('[[case]]\nname = "a"\ncompare_to = "z"\n', "case[0].compare_to = 'z': 'z' is not a case (a)"),
    ],
)
def test_a_mistake_in_a_study_file_is_refused_by_file_key_and_value(tmp_path, text, words):
    path = _write(tmp_path, text)
    with pytest.raises(DeckError) as caught:
        read_study(path)
    assert str(path) in str(caught.value) and words in str(caught.value)


def test_cases_that_start_from_another_run_after_it(tmp_path):
    text = (
        '[base]\nmodel = "reduced"\ninstants = [5]\n[[case]]\nname = "fine"\nmodel = "simplified"\n'
        'start_from = "coarse"\n[[case]]\nname = "coarse"\n[[case]]\nname = "other"\n'
    )
    study = read_study(_write(tmp_path, text))
    assert [[c.name for c in wave] for wave in study.waves()] == [["coarse", "other"], ["fine"]]
    cycle = '[[case]]\nname = "a"\nstart_from = "b"\n[[case]]\nname = "b"\nmodel = "reduced"\nstart_from = "a"\n'
    with pytest.raises(DeckError, match="the cases' start_from form a cycle"):
        read_study(_write(tmp_path, cycle, "cycle.toml"))


def test_each_case_is_compared_with_the_first_or_the_one_it_names(tmp_path):
    text = '[base]\nmodel = "reduced"\n' + "".join(f'[[case]]\nname = "{n}"\n' for n in "abc")
    assert read_study(_write(tmp_path, text)).compare_to == {"b": "a", "c": "a"}
    text = text.replace('name = "c"', 'name = "c"\ncompare_to = "b"').replace(
        '"reduced"', '"reduced"\ncompare_to = "c"'
    )
    assert read_study(_write(tmp_path, text, "own.toml")).compare_to == {"a": "c", "b": "c", "c": "b"}


def test_differences_are_taken_instant_by_instant_where_both_converged():
    from warpknee.report.comparison import comparison_differences

    rows = [
        {"case": "a", "stance_pct": 5.0, "converged": True, "max_unbalanced_Nm": 0.01, "tf total_N": 900.0},
        {"case": "a", "stance_pct": 50.0, "converged": True, "max_unbalanced_Nm": 0.02, "tf total_N": 1000.0},
        {"case": "b", "stance_pct": 5.0, "converged": True, "max_unbalanced_Nm": 0.05, "tf total_N": 950.0},
        {"case": "b", "stance_pct": 50.0, "converged": False, "max_unbalanced_Nm": 3.0, "tf total_N": 400.0},
        {"case": "b", "stance_pct": 75.0, "converged": True, "max_unbalanced_Nm": 0.01, "tf total_N": 700.0},
        {"case": "c", "stance_pct": 5.0, "converged": True, "max_unbalanced_Nm": 0.01, "tf total_N": None},
    ]
    diff = comparison_differences(rows, {"b": "a", "c": "a"})
    assert [(d["case"], d["compare_to"], d["stance_pct"], d["converged"]) for d in diff] == [
        ("b", "a", 5.0, True),
        ("b", "a", 50.0, False),
        ("c", "a", 5.0, True),
    ]  # b at 75 % has nothing to be compared with
    assert diff[0]["tf total_N"] == pytest.approx(50.0) and "max_unbalanced_Nm" not in diff[0]
    assert diff[1]["tf total_N"] is None and diff[2]["tf total_N"] is None


def test_the_built_in_studies_read_as_study_files():
    """Each built-in study (warpknee study NAME) is a study file shipped with the package, with
    METHOD 7's cases; ``warpknee study show NAME`` prints it to copy."""
    from warpknee.studies.study_file import BUILTIN_STUDIES, builtin_study_text, read_builtin_study

    cases = {n: [c.name for c in read_builtin_study(n).cases] for n in BUILTIN_STUDIES}
    assert cases["oa"] == ["normal", "severe-oa", "OA+E", "OA+E+P", "OA+M+C", "OA+E -50 %", "OA+E -75 %"]
    assert cases["gastrocnemius"] == ["Min-G", "Ref-G", "Max-G", "without the soleus", "ankle first"]
    assert cases["refinement"] == ["simplified", "refined"]
    oa = read_builtin_study("oa")
    assert oa.case("OA+M+C").configuration["tissues"] == TissueProperties(
        cartilage_E_scale=0.75, cartilage_nu=0.45, menisci_E_scale=0.75, menisci_nu=0.35
    )
    # the studies that compare angles hold them: an instant out of reach is reported, not re-solved
    for name in ("oa", "adduction"):
        assert all(c.configuration["instant"].out_of_reach == "stop" for c in read_builtin_study(name).cases)
    adduction = read_builtin_study("adduction")
    assert adduction.case("adduction -1.5 deg").gait == GaitChanges({"knee_adduction_deg": -1.5})
    max_g = read_builtin_study("gastrocnemius").case("Max-G").configuration["optimization"]
    assert (max_g.ankle_lever_arm_scale, max_g.pcsa_scale) == ({"SO": 0.8}, {"SO": 0.8})
    assert read_builtin_study("gastrocnemius").case("ankle first").configuration["optimization"].ankle_first
    assert read_builtin_study("refinement").case("refined").start_from == "simplified"
    # what each case's differences are taken from
    assert read_builtin_study("oa").compare_to == {
        "severe-oa": "normal",
        **{name: "severe-oa" for name in cases["oa"][2:]},
    }
    assert read_builtin_study("gastrocnemius").compare_to == {
        n: "Ref-G" for n in cases["gastrocnemius"] if n != "Ref-G"
    }
    assert read_builtin_study("refinement").compare_to == {"refined": "simplified"}
    assert builtin_study_text("oa").startswith("# warpknee study oa")
    every = adduction.at_instants((0.0, 50.0))
    assert all(c.instants == (0.0, 50.0) for c in every.cases) and adduction.cases[0].instants == (50.0,)
    with pytest.raises(KeyError, match="no instant at 33"):
        adduction.at_instants((33.0,))


def test_the_maps_read_the_largest_principal_log_strain():
    """A strain with principal values 1, -2 and 3 % in a rotated frame reads 3 %."""
    import numpy as np

    from warpknee.report.case_maps import max_principal_pct

    q, _ = np.linalg.qr(np.array([[1.0, 2.0, 0.5], [0.3, -1.0, 2.0], [2.0, 0.1, 1.0]]))
    strain = q @ np.diag([0.01, -0.02, 0.03]) @ q.T
    assert max_principal_pct(np.stack([strain.ravel(), np.zeros(9)])) == pytest.approx([3.0, 0.0])


def test_the_femoral_maps_unroll_the_condyles_about_their_sagittal_centre():
    """Elements whose centres lie on a circle of 20 mm about (3, 4) mm in the sagittal plane, at
    -90, 0 and 60 degrees from the most distal point (anterior positive), map to arc lengths
    -10 pi, 0 and 20 pi / 3 mm, across at their Z."""
    from types import SimpleNamespace

    import numpy as np

    from warpknee.report.case_maps import femoral_map_coordinates

    radius, centre = 20.0, np.array([3.0, 4.0])
    angles = np.radians([-90.0, 0.0, 60.0])
    arc = np.c_[centre[0] + radius * np.sin(angles), centre[1] - radius * np.cos(angles)]
    points = np.concatenate([np.c_[arc, np.full(3, z)] for z in (-20.0, 20.0)])
    # each "element" one node eight times over, so its centre is that node
    mesh = SimpleNamespace(points=points, hexes=np.repeat(np.arange(6)[:, None], 8, axis=1))
    layers = {"femoral cartilage medial": (np.array([[0, 1, 2], [0, 1, 2]]),)}
    layers["femoral cartilage lateral"] = (np.array([[3, 4, 5], [3, 4, 5]]),)
    where = femoral_map_coordinates(mesh, layers)
    for side, z in (("medial", -20.0), ("lateral", 20.0)):
        assert where[side].shape == (2, 3, 2)
        assert where[side][0, :, 0] == pytest.approx([z] * 3)
        assert where[side][-1, :, 1] == pytest.approx(radius * angles)
