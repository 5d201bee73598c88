"""A solve's state as flat named arrays (for .npz files) and back."""

from __future__ import annotations

import numpy as np


def state_arrays(prefix: str, state: dict) -> dict[str, np.ndarray]:
    """A solver state (``{"u", "loads", "multipliers"}``) as named arrays, names led by ``prefix``."""
    loads = state["loads"]
    out = {
        f"{prefix}u": state["u"],
        f"{prefix}displacement": loads.displacement,
        f"{prefix}force": loads.force,
        f"{prefix}pressure": loads.pressure,
        f"{prefix}prestrain": np.array(loads.prestrain),
    }
    out.update({f"{prefix}multiplier_{i}": m for i, m in enumerate(state["multipliers"])})
    return {k: np.array(v, copy=True) for k, v in out.items()}


def arrays_state(prefix: str, arrays: dict[str, np.ndarray], problem) -> dict:
    """The solver state ``state_arrays`` wrote with ``prefix``."""
    loads = problem.zero_loads()
    loads.displacement, loads.force = arrays[f"{prefix}displacement"].copy(), arrays[f"{prefix}force"].copy()
    loads.pressure, loads.prestrain = arrays[f"{prefix}pressure"].copy(), float(arrays[f"{prefix}prestrain"])
    n = sum(1 for k in arrays if k.startswith(f"{prefix}multiplier_"))
    return {
        "u": arrays[f"{prefix}u"].copy(),
        "loads": loads,
        "multipliers": [arrays[f"{prefix}multiplier_{i}"] for i in range(n)],
    }
