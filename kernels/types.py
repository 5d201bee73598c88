"""Shared float64 Warp types."""

import warp as wp

vec24d = wp.types.vector(length=24, dtype=wp.float64)
mat99d = wp.types.matrix(shape=(9, 9), dtype=wp.float64)
