"""Kernel launches split over CPU threads (fe/launch.py) give the whole launch's result."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import reduced_knee

from warpknee.deck.fibrils import faces_in_node_set
from warpknee.fe import launch
from warpknee.fe.builder import build_problem
from warpknee.geometry.generators import box_mesh
from warpknee.model import NeoHookean
from warpknee.model.fibrils import TYPE_I, TYPE_II, HexFibrils, Membranes


def test_ranges_are_contiguous_cover_every_item_and_respect_the_minimum():
    assert launch._ranges(10, 3, 2) == [(0, 3), (3, 6), (6, 10)]
    assert launch._ranges(10, 8, 4) == [(0, 5), (5, 10)]  # at most dim // min_items ranges
    assert launch._ranges(3, 4, 8) == [(0, 3)]
    assert launch._ranges(0, 2, 1) == [(0, 0)]


def test_cpu_threads_follow_the_environment(monkeypatch):
    monkeypatch.setenv("WARPKNEE_THREADS", "3")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert launch.cpu_threads() == 3
    monkeypatch.delenv("WARPKNEE_THREADS")
    assert launch.cpu_threads() == 1
    monkeypatch.setenv("WARPKNEE_THREADS", "two")
    with pytest.raises(ValueError, match=r"WARPKNEE_THREADS.*'two'"):
        launch.cpu_threads()


def _counting_launches(monkeypatch) -> list[str]:
    launched: list[str] = []
    whole = launch.wp.launch

    def counting(kernel, dim, **kwargs):
        launched.append(kernel.key)
        return whole(kernel, dim=dim, **kwargs)

    monkeypatch.setattr(launch.wp, "launch", counting)
    return launched


def _evaluate(monkeypatch, prob, u, loads, threads: int) -> tuple[np.ndarray, np.ndarray]:
    monkeypatch.setenv("WARPKNEE_THREADS", str(threads))
    ev = prob.evaluate(u, loads, want_tangent=True)
    return ev.residual.copy(), prob.matrix.values.numpy().copy()


def _same_on_one_and_three_threads(monkeypatch, prob, u, loads, kernels: tuple[str, ...]) -> None:
    """One thread, then three uneven ranges per kernel: every entry of the residual and the
    tangent equal, and each of ``kernels`` did run split (once per range)."""
    launched = _counting_launches(monkeypatch)
    r1, k1 = _evaluate(monkeypatch, prob, u, loads, 1)
    one = list(launched)
    launched.clear()
    monkeypatch.setattr(launch, "MIN_ITEMS_PER_THREAD", 4)
    r3, k3 = _evaluate(monkeypatch, prob, u, loads, 3)
    assert np.array_equal(r1, r3) and np.array_equal(k1, k3)
    for name in kernels:
        assert sum(name in k for k in launched) > sum(name in k for k in one), name


def test_fibril_networks_evaluate_bit_for_bit_the_same_on_any_number_of_threads(monkeypatch):
    mesh = box_mesh((2.0, 2.0, 1.0), (4, 4, 3), distortion=0.15, seed=3)
    fams = [
        HexFibrils("net", mesh.element_sets["all"], "principal", 0.18, TYPE_II),
        HexFibrils("x", mesh.element_sets["all"], "fixed", 0.14, TYPE_I, directions=(1.0, 0.0, 0.0)),
    ]
    quads = faces_in_node_set(mesh, np.flatnonzero(np.isclose(mesh.points[:, 2], 1.0)))
    mem = Membranes("top", quads, "uniform", 0.2, TYPE_I)
    fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
    fixed[np.isclose(mesh.points[:, 2], 0.0)] = True
    layout = build_problem(
        mesh,
        [(NeoHookean(E=10.0, nu=0.45), mesh.element_sets["all"])],
        "cpu",
        fixed_mesh=fixed,
        fibrils=fams,
        membranes=[mem],
    )
    u = 0.05 * np.random.default_rng(1).standard_normal((mesh.n_nodes, 3))
    prob = layout.problem
    _same_on_one_and_three_threads(
        monkeypatch, prob, u, prob.zero_loads(), ("hex_local", "hex_fibrils", "quad_membranes", "gather_vectors")
    )


def test_the_knee_evaluates_bit_for_bit_the_same_on_any_number_of_threads(monkeypatch):
    """The reduced knee in contact: hexahedra, mortar segments and their finite-difference
    tangent, assembly gathers."""
    from warpknee.knee.options import KneeRunOptions
    from warpknee.knee.run import KneeRun

    run = KneeRun.start(reduced_knee(), KneeRunOptions())
    run.solve("load", run.loads(axial_N=100.0), increments=1)
    prob = run.layout.problem
    _same_on_one_and_three_threads(
        monkeypatch,
        prob,
        run.solver.u.copy(),
        run.solver.loads,
        ("hex_local", "mortar_segments", "mortar_segment_jacobian", "gather_blocks_transformed"),
    )
