"""Small builders shared by the tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import warp as wp
from warpknee.kernels import hex8

from warpknee.fe.linear import make_linear_solver
from warpknee.fe.newton import NewtonOptions, NewtonSolver
from warpknee.fe.problem import StaticProblem
from warpknee.fe.solid import HexSolid, element_parameters, reference_gradients
from warpknee.geometry.knee.assemble import assemble
from warpknee.geometry.knee.dimensions import RESOLUTIONS, KneeDimensions, KneeSpec
from warpknee.geometry.mesh import HexMesh
from warpknee.knee.model import Knee

ROOT = Path(__file__).resolve().parents[1]  # the project's checkout


def make_solver(
    mesh: HexMesh, material, fixed, device="cpu", mean_dilatation=True, linear="direct", faces=None, **linear_options
) -> NewtonSolver:
    model, params = element_parameters(mesh.n_elements, [(material, mesh.element_sets["all"])])
    solid = HexSolid(mesh, model, params, device, mean_dilatation=mean_dilatation)
    problem = StaticProblem(solid, fixed, faces)
    return NewtonSolver(problem, make_linear_solver(linear, **linear_options), NewtonOptions(rtol=1e-10))


def element_local(x_ref, u, model, params, mean_dilatation, device="cpu"):
    """Force (24,) and tangent (24, 24) of one element."""
    conn = wp.array(np.arange(8, dtype=np.int32).reshape(1, 8), dtype=wp.int32, device=device)
    fe = wp.zeros((1, 8), dtype=wp.vec3d, device=device)
    ke = wp.zeros((1, 64), dtype=wp.mat33d, device=device)
    en = wp.zeros(1, dtype=wp.float64, device=device)
    jm = wp.zeros(1, dtype=wp.float64, device=device)
    grad0, w0 = reference_gradients(conn, wp.array(x_ref, dtype=wp.vec3d, device=device))
    wp.launch(
        hex8.hex_local,
        dim=1,
        inputs=[
            conn,
            grad0,
            w0,
            wp.array(u, dtype=wp.vec3d, device=device),
            wp.array([model], dtype=wp.int32, device=device),
            wp.array(np.asarray(params, dtype=float).reshape(1, 3), dtype=wp.float64, device=device),
            float(mean_dilatation),
            1,
            fe,
            ke,
            en,
            jm,
        ],
        device=device,
    )
    k = ke.numpy()[0].reshape(8, 8, 3, 3).transpose(0, 2, 1, 3).reshape(24, 24)
    return fe.numpy()[0].reshape(24), k, float(en.numpy()[0])


UNIT_CUBE = np.array(
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=float
)


def reduced_knee(**dimensions: float) -> Knee:
    """The tests' reduced knee (3 mm elements), with ``dimensions`` (mm, degrees) changed from the defaults."""
    spec = KneeSpec(RESOLUTIONS["reduced"], KneeDimensions(**dimensions))
    mesh, info = assemble(spec)
    return Knee._from_parts("reduced", mesh, info, spec)
