"""Ray casting against a triangle mesh (geometry construction and inspection)."""

import warp as wp


@wp.kernel(enable_backward=False)
def ray_distances(
    mesh: wp.uint64,
    origins: wp.array(dtype=wp.vec3),
    directions: wp.array(dtype=wp.vec3),
    max_distance: wp.float32,
    out: wp.array(dtype=wp.float32),
):
    """Distance along each ray to the first triangle it hits, or -1 where it hits none."""
    i = wp.tid()
    q = wp.mesh_query_ray(mesh, origins[i], directions[i], max_distance)
    if q.result:
        out[i] = q.t
    else:
        out[i] = wp.float32(-1.0)


@wp.kernel(enable_backward=False)
def signed_distances(
    mesh: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    max_distance: wp.float32,
    out: wp.array(dtype=wp.float32),
):
    """Distance from each point to a closed triangle mesh, negative inside it (sign from the
    angle-weighted pseudo-normal), or ``max_distance`` where no face lies closer."""
    i = wp.tid()
    p = points[i]
    q = wp.mesh_query_point_sign_normal(mesh, p, max_distance, wp.float32(1.0e-3))
    if q.result:
        c = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
        out[i] = q.sign * wp.length(p - c)
    else:
        out[i] = max_distance
