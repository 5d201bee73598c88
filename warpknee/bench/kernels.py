"""``warpknee bench kernels``: hexahedra per second for internal force + consistent tangent.

The peer is scikit-fem assembling the same compressible neo-Hookean tangent and residual
(fully integrated 2x2x2 hexahedra, vectorised numpy) on the same mesh and state.
"""

from __future__ import annotations

import numpy as np

from warpknee.bench.timing import best_of, machine, print_table, save
from warpknee.fe.device import init_warp, resolve_device
from warpknee.fe.launch import cpu_threads, using_threads
from warpknee.fe.problem import StaticProblem
from warpknee.fe.solid import HexSolid, element_parameters
from warpknee.geometry.generators import box_mesh
from warpknee.model import NeoHookean, Ogden

MATERIAL = dict(E=12.0, nu=0.45)


def _mesh(n_elements: int):
    k = max(1, round(n_elements ** (1 / 3)))
    mesh = box_mesh((float(k), float(k), float(k)), (k, k, k), distortion=0.1, seed=1)
    rng = np.random.default_rng(0)
    u = 0.01 * rng.standard_normal((mesh.n_nodes, 3))
    return mesh, u


def _skfem_time(mesh, u: np.ndarray, repeat: int) -> float:
    import time

    from skfem import Basis, BilinearForm, ElementHex1, ElementVector, LinearForm, asm
    from skfem.helpers import ddot, det, grad, inv, mul, trace, transpose

    mat = NeoHookean(**MATERIAL)
    mu, lam = float(mat.mu), float(mat.lame_lambda)
    import meshio
    from skfem.io.meshio import from_meshio

    m = from_meshio(meshio.Mesh(mesh.points, [("hexahedron", mesh.hexes)]))  # reorders VTK hexahedra
    basis = Basis(m, ElementVector(ElementHex1()), intorder=3)  # 2x2x2 Gauss points
    dofs = np.zeros(basis.N)
    dofs[basis.nodal_dofs] = u.T  # nodal_dofs: (3, n_nodes)
    field = basis.interpolate(dofs)

    def deformation(w):
        g = grad(w["u"])
        return g + np.eye(3)[:, :, None, None]

    @BilinearForm
    def tangent(du, v, w):
        f = deformation(w)
        finv = inv(f)
        j = det(f)
        gu, gv = grad(du), grad(v)
        t1 = mu * ddot(gu, gv)
        t2 = (mu - lam * np.log(j)) * trace(mul(mul(finv, gu), mul(finv, gv)))
        t3 = lam * trace(mul(finv, gu)) * trace(mul(finv, gv))
        return t1 + t2 + t3

    @LinearForm
    def residual(v, w):
        f = deformation(w)
        p = mu * (f - transpose(inv(f))) + lam * np.log(det(f)) * transpose(inv(f))
        return ddot(p, grad(v))

    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        asm(tangent, basis, u=field)
        asm(residual, basis, u=field)
        best = min(best, time.perf_counter() - t0)
    return best


def run_kernel_bench(sizes=None, device="cpu", peer=True, out=None, repeat=3, peer_limit=200_000) -> dict:
    """Time local force + tangent, and the deterministic gather into BSR, per mesh size.

    The scikit-fem peer is skipped above ``peer_limit`` elements (it needs about 0.2 s per
    100 hexahedra here and tens of GB at 1M).
    """
    init_warp()
    device = resolve_device(device)
    sizes = sizes or [10_000, 100_000, 1_000_000]
    threads = cpu_threads() if device == "cpu" else 1  # on a GPU a launch is one launch
    rows, data = [], {"machine": machine(device), "threads": threads, "rows": []}
    for n in sizes:
        mesh, u = _mesh(n)
        row = {"elements": mesh.n_elements}
        for name, mat in (("neo-hookean", NeoHookean(**MATERIAL)), ("ogden", Ogden(**MATERIAL, alpha=5.0))):
            model, params = element_parameters(mesh.n_elements, [(mat, mesh.element_sets["all"])])
            solid = HexSolid(mesh, model, params, device)
            prob = StaticProblem(solid, np.zeros((mesh.n_nodes, 3), dtype=bool))
            prob.u.assign(u)
            solid.evaluate(prob.u, True)  # compile and warm up

            def gather(p=prob, s=solid):
                p.hex_gather.vectors(s.fe, p.f_int)
                p.hex_gather.blocks(s.ke, p.matrix, p.left_ops, p.right_ops, add=False)

            gather()
            times = {}
            for n_threads in sorted({1, threads}):
                with using_threads(n_threads):
                    t_local = best_of(lambda s=solid, p=prob: s.evaluate(p.u, True), repeat, device)
                    times[n_threads] = (t_local, best_of(gather, repeat, device))
            t_local, t_gather = times[threads]
            t1, n = sum(times[1]), mesh.n_elements
            row[name] = {
                "local_s": t_local,
                "gather_s": t_gather,
                "hex_per_s": n / (t_local + t_gather),
                "threads": threads,
                "one_thread_s": t1,
                "hex_per_s_one_thread": n / t1,
            }
            del solid, prob
        if peer and mesh.n_elements <= peer_limit:
            try:
                t_peer = _skfem_time(mesh, u, max(1, repeat - 1))
                row["skfem"] = {"seconds": t_peer, "hex_per_s": mesh.n_elements / t_peer}
            except ImportError:
                print("scikit-fem is not installed (pip install 'warpknee[bench]'): peer skipped")
                peer = False
        data["rows"].append(row)
        nh = row["neo-hookean"]
        sk = row.get("skfem")
        rows.append(
            [
                f"{mesh.n_elements:,}",
                f"{nh['hex_per_s_one_thread']:,.0f}",
                f"{nh['hex_per_s']:,.0f}",
                f"{row['ogden']['hex_per_s']:,.0f}",
                f"{nh['local_s']:.3f} + {nh['gather_s']:.3f}",
                f"{sk['hex_per_s']:,.0f}" if sk else "not run",
                f"{nh['hex_per_s'] / sk['hex_per_s']:.1f}x" if sk else "-",
            ]
        )
    print_table(
        f"Hexahedra per second, force + tangent assembled into BSR ({data['machine']})",
        [
            "elements",
            "neo-Hookean, 1 thread",
            f"neo-Hookean, {threads} threads",
            f"Ogden a=5, {threads} threads",
            "NH local + gather (s)",
            "scikit-fem NH",
            "warpknee / skfem",
        ],
        rows,
        data=data,
    )
    save(out, data)
    return data
