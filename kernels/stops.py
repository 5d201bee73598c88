"""One-sided rigid stops: a sphere on a body against a plane fixed in space.

The gap is g = n . x - offset - radius for the sphere's centre x, the plane's unit normal n
(pointing to the free side) and offset (n . x on the plane). Where the sphere passes into
the plane by d = -g > 0, the plane pushes it back along n with f(d) = k d^2 / (2 d_t) for
d <= d_t, k (d - d_t / 2) beyond: the tension-only law of the ligaments, in penetration. It is
C1 at first touch, so Newton sees a continuous tangent when a stop engages.
"""

import warp as wp

from .laws import toe_linear

wp.set_module_options({"max_unroll": 1})


@wp.kernel(enable_backward=False)
def plane_stop_local(
    nodes: wp.array2d(dtype=wp.int32),
    x_ref: wp.array(dtype=wp.vec3d),
    disp: wp.array(dtype=wp.vec3d),
    normal: wp.array(dtype=wp.vec3d),
    offset: wp.array(dtype=wp.float64),
    radius: wp.array(dtype=wp.float64),
    stiffness: wp.array(dtype=wp.float64),
    transition: wp.array(dtype=wp.float64),
    fe: wp.array2d(dtype=wp.vec3d),
    ke: wp.array2d(dtype=wp.mat33d),
    force: wp.array(dtype=wp.float64),
    gap: wp.array(dtype=wp.float64),
):
    """Internal force (N) on the sphere's centre, its 1x1-block tangent (N/mm), the plane's
    push (N, >= 0) and the gap (mm, negative where it presses) per stop."""
    s = wp.tid()
    a = nodes[s, 0]
    n = normal[s]
    g = wp.dot(n, x_ref[a] + disp[a]) - offset[s] - radius[s]
    f, df = toe_linear(-g, stiffness[s], transition[s])
    # the plane pushes the centre along +n: the internal (resisting) force is -f n, and
    # d(-f n)/dx = f'(d) n n^T since d = -g falls as the centre moves along n
    fe[s, 0] = -f * n
    ke[s, 0] = df * wp.outer(n, n)
    force[s] = f
    gap[s] = g
