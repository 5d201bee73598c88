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
