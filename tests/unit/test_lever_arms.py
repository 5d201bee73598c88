"""Moment arms against tendon excursion (finite differences of path length) and anatomy."""

import numpy as np
import pytest

from warpknee.msk.lever_arms import RigidKnee, ankle_lever_arms, hip_lever_arms, path_length
from warpknee.msk.muscles import muscle_table
from warpknee.msk.skeleton import Pose, Skeleton

HIP = [n for n, m in muscle_table().items() if "hip" in m.crosses]
ANKLE = [n for n, m in muscle_table().items() if "ankle" in m.crosses]
POSES = [Pose((20.0, 6.0, 1.0), (17.0, 1.8, 2.0), 3.0), Pose((-8.0, 2.0, -3.0), (6.0, 1.5, -1.0), 12.0)]


@pytest.mark.parametrize("pose", POSES)
def test_hip_lever_arms_equal_tendon_excursion(pose):
    """r_j = -dL/dtheta_j for each hip JCS angle (virtual work of a unit muscle force)."""
    sk = Skeleton()
    arms = hip_lever_arms(HIP, pose, sk)
    h = 1e-6
    for j in range(3):
        dp, dm = list(pose.hip), list(pose.hip)
        dp[j] += np.degrees(h)
        dm[j] -= np.degrees(h)
        for i, name in enumerate(HIP):
            lp = path_length(name, Pose(tuple(dp), pose.knee, pose.ankle), sk, joint="hip")
            lm = path_length(name, Pose(tuple(dm), pose.knee, pose.ankle), sk, joint="hip")
            assert arms[i, j] == pytest.approx(-(lp - lm) / (2 * h), abs=1e-8), (name, j)


@pytest.mark.parametrize("pose", POSES)
def test_ankle_lever_arms_equal_tendon_excursion(pose):
    sk = Skeleton()
    arms = ankle_lever_arms(ANKLE, pose, sk)
    h = 1e-6
    for i, name in enumerate(ANKLE):
        lp = path_length(name, Pose(pose.hip, pose.knee, pose.ankle + np.degrees(h)), sk, joint="ankle")
        lm = path_length(name, Pose(pose.hip, pose.knee, pose.ankle - np.degrees(h)), sk, joint="ankle")
        assert arms[i] == pytest.approx(-(lp - lm) / (2 * h), abs=1e-8), name


def test_lever_arm_signs_match_anatomy():
    pose = POSES[0]
    sk = Skeleton()
    hip = dict(zip(HIP, hip_lever_arms(HIP, pose, sk), strict=True))
    assert hip["ILA"][0] > 0 and hip["GMAX2"][0] < 0  # flexor, extensor
    assert hip["GMED1"][1] < 0 and hip["ADL"][1] > 0  # abductor, adductor
    ankle = dict(zip(ANKLE, ankle_lever_arms(ANKLE, pose, sk), strict=True))
    assert ankle["TA"] > 0 and ankle["SO"] < 0 and ankle["GM"] < 0
    knee = RigidKnee(equations=("flexion", "adduction", "internal"))
    names = ["VL", "RF", "BFLH", "SM", "GM", "SO"]
    k = dict(zip(names, knee.lever_arms(names, pose), strict=True))
    assert k["VL"][0] < -0.02 and k["RF"][0] < -0.02  # knee extensors through the patellar tendon
    assert k["BFLH"][0] > 0.01 and k["SM"][0] > 0.01 and k["GM"][0] > 0.0  # knee flexors
    assert np.all(k["SO"] == 0.0)  # does not cross the knee
    assert k["BFLH"][2] < 0 < k["SM"][2]  # biceps rotates the tibia externally, semimembranosus internally
