"""Geometric selection of nodes and elements (mm)."""

from __future__ import annotations

import numpy as np


def nodes_on_plane(points: np.ndarray, point, normal, tol: float) -> np.ndarray:
    n = np.asarray(normal, dtype=float)
    norm = np.linalg.norm(n)
    if norm == 0.0:
        raise ValueError("plane normal must be non-zero")
    dist = (points - np.asarray(point, dtype=float)) @ (n / norm)
    return np.flatnonzero(np.abs(dist) <= tol).astype(np.int32)


def inside_box(points: np.ndarray, lo, hi, tol: float = 0.0) -> np.ndarray:
    lo = np.asarray(lo, dtype=float) - tol
    hi = np.asarray(hi, dtype=float) + tol
    return np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1)).astype(np.int32)
