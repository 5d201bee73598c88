"""Grood-Suntay JCS: angle and moment round trips, virtual work, clinical senses."""

import numpy as np
import pytest

from warpknee.model.jcs import HIP_RIGHT, KNEE_RIGHT


def _random_angles(rng, n):
    return np.stack([rng.uniform(-30, 120, n), rng.uniform(-60, 60, n), rng.uniform(-60, 60, n)], axis=1)


@pytest.mark.parametrize("jcs", [KNEE_RIGHT, HIP_RIGHT], ids=lambda j: j.name)
def test_angle_round_trip(jcs, rng):
    for ang in _random_angles(rng, 200):
        r = jcs.rotation(ang)
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-14) and np.linalg.det(r) == pytest.approx(1.0)
        assert np.allclose(jcs.angles(r), ang, atol=1e-10)


@pytest.mark.parametrize("jcs", [KNEE_RIGHT, HIP_RIGHT], ids=lambda j: j.name)
def test_moment_round_trip_and_dual_basis(jcs, rng):
    for ang in _random_angles(rng, 50):
        r = jcs.rotation(ang)
        m = rng.standard_normal(3)
        comps = jcs.moments_from_vector(m, r)
        assert np.allclose(jcs.vector_from_moments(comps, r), m, atol=1e-12)
        assert np.allclose(jcs.dual_basis(r).T @ jcs.axes(r), np.eye(3), atol=1e-12)
        assert np.allclose(jcs.dual_basis(r) @ comps, m, atol=1e-12)


@pytest.mark.parametrize("jcs", [KNEE_RIGHT, HIP_RIGHT], ids=lambda j: j.name)
def test_components_are_conjugate_to_angles(jcs, rng):
    """m . omega = M_i dtheta_i for a small rotation about each JCS axis in turn."""
    h = 1e-6
    for ang in _random_angles(rng, 20):
        r0 = jcs.rotation(ang)
        m = rng.standard_normal(3)
        comps = jcs.moments_from_vector(m, r0)
        for i in range(3):
            d = np.zeros(3)
            d[i] = h
            dr = jcs.rotation(np.radians(ang) + d, degrees=False) @ r0.T
            omega = 0.5 * np.array([dr[2, 1] - dr[1, 2], dr[0, 2] - dr[2, 0], dr[1, 0] - dr[0, 1]])
            assert m @ omega == pytest.approx(comps[i] * h, rel=1e-5, abs=1e-12)


def test_clinical_senses_right_knee():
    tuberosity = np.array([34.9, -48.2, 13.4])  # patellar tendon insertion (METHOD 4.2)
    flexed = KNEE_RIGHT.rotation([90.0, 0.0, 0.0]) @ tuberosity
    assert flexed == pytest.approx([-48.2, -34.9, 13.4])  # swung back and down
    ankle = np.array([0.0, -387.0, 0.0])
    varus = KNEE_RIGHT.rotation([0.0, 5.0, 0.0]) @ ankle
    assert varus[2] < 0  # adduction moves the ankle medially (Z lateral)
    internal = KNEE_RIGHT.rotation([0.0, 0.0, 10.0]) @ np.array([1.0, 0.0, 0.0])
    assert internal[2] < 0  # internal rotation turns the tibia's front medially
    thigh = HIP_RIGHT.rotation([30.0, 0.0, 0.0]) @ np.array([0.0, -356.0, 0.0])
    assert thigh[0] > 0  # hip flexion brings the knee forward


@pytest.mark.parametrize("jcs", [KNEE_RIGHT, HIP_RIGHT], ids=lambda j: j.name)
def test_the_mirrored_jcs_gives_the_reflected_orientation_and_moments(jcs, rng):
    """The mirror-image joint's JCS: the same clinical angles give S R S (S the reflection
    z -> -z), and a reflected moment (an axial vector: -S m) has the same JCS components."""
    left = jcs.mirrored()
    s = np.diag([1.0, 1.0, -1.0])
    for ang in _random_angles(rng, 50):
        r = jcs.rotation(ang)
        assert np.allclose(left.rotation(ang), s @ r @ s, atol=1e-14)
        assert np.allclose(left.angles(s @ r @ s), ang, atol=1e-10)
        m = rng.normal(size=3) * 10.0
        assert np.allclose(left.moments_from_vector(-s @ m, s @ r @ s), jcs.moments_from_vector(m, r), atol=1e-12)
