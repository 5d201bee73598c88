"""Every example under examples/ runs, in reduced size, and gives the number it is about
(DESIGN.md, "Quality habits"): the scripts are the user's first contact, so they must not rot."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_example_is_tested():
    tested = {"stance", "compression", "flexion", "muscles", "make_stacked_blocks"} | {
        f"deck_{d}" for d in ("block_compression", "cartilage_slab_network", "knee_ligaments", "stacked_blocks_contact")
    }
    assert {p.stem for p in EXAMPLES.glob("*.py")} == tested
    decks = {p.stem for p in (EXAMPLES / "decks").glob("*.toml")}
    assert {f"deck_{d}" for d in decks} <= tested, "every deck has its script"


def test_stance_example_converges_on_the_reduced_knee(tmp_path, capsys):
    summary = _load("stance").main("reduced", instants=(0.0,), out=str(tmp_path))
    instant = summary["instants"][0]
    assert instant["converged"] and instant["max_unbalanced_Nm"] < 0.1
    assert instant["contact"]["tf_medial"]["force_N"] > 0.0
    assert "0.0 % of stance: converged True" in capsys.readouterr().out
    assert (tmp_path / "summary.json").exists() and summary["meta"]["configuration"]["instant"]["mode"] == "global"


def test_compression_example_carries_the_load_through_both_plateaus(tmp_path, capsys):
    summary = _load("compression").main("reduced", max_force_N=250.0, levels=1, out=str(tmp_path))
    level = summary["levels"][-1]
    c = level["contact"]
    # the tibia in equilibrium: the plateaus carry the axial load and the ligaments' pull across the joint
    assert level["tibia_balance"]["relative"] < 1e-6 and level["tightened"]
    assert c["tf_medial"]["force_N"] > 0.0 and c["tf_lateral"]["force_N"] > 0.0
    assert c["tf_medial"]["force_N"] + c["tf_lateral"]["force_N"] > 250.0
    assert summary["meta"]["completed"] and "250 N: medial" in capsys.readouterr().out


def test_flexion_example_flexes_the_knee(tmp_path, capsys):
    summary = _load("flexion").main("reduced", max_angle_deg=15.0, step_deg=15.0, out=str(tmp_path))
    assert summary["meta"]["completed"] and [lv["flexion_deg"] for lv in summary["levels"]] == [0.0, 15.0]
    assert summary["levels"][-1]["tibia"]["rotation_deg"]["flexion"] == pytest.approx(15.0, abs=1e-6)
    assert "15.0 deg: tibia internal" in capsys.readouterr().out


def test_muscles_example_agrees_with_cvxpy(capsys):
    rows = _load("muscles").main("normal", "global", [25.0])
    assert rows[0].cvxpy_difference < 1e-3
    assert "largest SLSQP - cvxpy difference" in capsys.readouterr().out


@pytest.mark.parametrize(
    "deck, number, value",
    [
        ("block_compression", lambda r: r["reactions"]["bottom"]["force_N"][2], 29.175),
        ("cartilage_slab_network", lambda r: r["reactions"]["bone"]["force_N"][2], 29.311),
        ("knee_ligaments", lambda r: r["springs"]["sMCL"]["force_N"], 57.185),
        # the contact force is the base's reaction: the blocks' statics
        ("stacked_blocks_contact", lambda r: r["contact"]["interface"]["force_magnitude_N"], 2.081),
    ],
)
def test_deck_examples_give_their_numbers(deck, number, value, tmp_path):
    result = _load(f"deck_{deck}").main(str(tmp_path))
    assert result["status"] == "completed"
    assert number(result) == pytest.approx(value, rel=2e-3)
    if deck == "stacked_blocks_contact":
        assert number(result) == pytest.approx(result["reactions"]["base"]["force_N"][2], rel=1e-6)


def test_an_example_runs_as_a_script(tmp_path):
    run = subprocess.run(
        [sys.executable, str(EXAMPLES / "muscles.py"), "normal", "local"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr
    assert "Muscle forces (N), cohort normal, local mode" in run.stdout
    assert "largest SLSQP - cvxpy difference" in run.stdout


def test_the_stacked_blocks_mesh_is_the_one_its_script_makes(tmp_path):
    import meshio

    shipped = meshio.read(EXAMPLES / "decks" / "stacked_blocks.inp")
    run = subprocess.run(
        [sys.executable, str(EXAMPLES / "make_stacked_blocks.py"), str(tmp_path / "blocks.inp")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    made = meshio.read(tmp_path / "blocks.inp")
    np.testing.assert_allclose(made.points, shipped.points)
    assert np.array_equal(made.cells_dict["hexahedron"], shipped.cells_dict["hexahedron"])
