"""The muscle study on the reduced knee at full extension: the gastrocnemius flexes the knee with
a lever arm of a couple of centimetres and the quadriceps extends it; held rotations stay where
they are held; the gastrocnemius's origin moved back lengthens its arm by about as much."""

from __future__ import annotations

import pytest
from helpers import reduced_knee

from warpknee.studies.muscle import MusclePlan, pcsa_shares, run_muscle_study


@pytest.fixture(scope="module")
def knee():
    return reduced_knee()


def _level(knee, tmp_path, **plan) -> dict:
    summary = run_muscle_study(knee, tmp_path, MusclePlan(angles_deg=(0.0,), levels=1, **plan), progress=lambda _: None)
    assert summary["meta"]["completed"], summary["meta"]["message"]
    (level,) = summary["angles"][0]["levels"]
    return level


@pytest.fixture(scope="module")
def gastrocnemius(knee, tmp_path_factory) -> dict:
    folder = tmp_path_factory.mktemp("gastrocnemius")
    return {**_level(knee, folder), "folder": folder}


def test_the_gastrocnemius_flexes_the_extended_knee(gastrocnemius):
    assert gastrocnemius["force_N"] == 1000.0
    assert gastrocnemius["flexion_moment_Nm"] > 0.0
    # the gastrocnemius's knee flexion arm near extension: 1-3 cm (Buford et al. 1997; Spoor 1990)
    assert 10.0 < gastrocnemius["lever_arm_mm"] < 35.0
    assert gastrocnemius["lever_arm_mm"] == pytest.approx(1e3 * gastrocnemius["flexion_moment_Nm"] / 1000.0)
    assert abs(gastrocnemius["tibia_rotation_deg"]["internal"]) > 0.1  # free: the knee turns
    table = (gastrocnemius["folder"] / "muscle.csv").read_text().splitlines()
    assert table[0].startswith("flexion_deg,force_N,flexion_moment_Nm,lever_arm_mm,ACL-am_N") and len(table) == 2
    assert pcsa_shares("gastrocnemius") == pytest.approx({"GM": 2596.667 / 3735.0, "GL": 1138.333 / 3735.0})


def test_held_rotations_do_not_move(knee, tmp_path):
    held = _level(knee, tmp_path, held="both")
    assert held["tibia_rotation_deg"] == {
        "adduction": pytest.approx(0.0, abs=1e-9),
        "internal": pytest.approx(0.0, abs=1e-9),
    }
    assert held["flexion_moment_Nm"] > 0.0


@pytest.mark.slow
def test_the_quadriceps_extends_it(knee, tmp_path):
    assert _level(knee, tmp_path, group="quadriceps")["flexion_moment_Nm"] < 0.0


@pytest.mark.slow
def test_an_origin_moved_back_lengthens_the_arm(knee, gastrocnemius, tmp_path):
    """The gastrocnemius's line passes behind the extended knee: its origin 4 mm further back
    (femur frame -X) moves the line back by about as much."""
    back = _level(knee, tmp_path, origin_shift_mm=(-4.0, 0.0, 0.0))
    assert 2.0 < back["lever_arm_mm"] - gastrocnemius["lever_arm_mm"] < 6.0
