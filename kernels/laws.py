"""One-dimensional constitutive laws shared by ligaments and collagen fibrils."""

import warp as wp


@wp.func
def toe_linear(e: wp.float64, stiffness: wp.float64, e_t: wp.float64):
    """Tension-only law with a quadratic toe: s = k e^2 / (2 e_t) for 0 < e <= e_t,
    k (e - e_t / 2) beyond, 0 for e <= 0 (METHOD 4.4 and 4.5). Returns (s, ds/de); it is C1 at
    e = 0 and at e = e_t."""
    if e <= wp.float64(0.0):
        return wp.float64(0.0), wp.float64(0.0)
    if e <= e_t:
        return stiffness * e * e / (wp.float64(2.0) * e_t), stiffness * e / e_t
    return stiffness * (e - wp.float64(0.5) * e_t), stiffness
