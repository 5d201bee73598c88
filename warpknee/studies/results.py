"""What an instant reports from its FE state: contact, ligaments, bodies, passive moments and
the peaks of cartilage strain and fibril strain (METHOD section 6)."""

from __future__ import annotations

import numpy as np

from warpknee.knee import CARTILAGE_PARTS, MENISCI

ZONES = ((0.15, "superficial"), (0.375, "transitional"), (1.0, "deep"))  # depth fraction from the surface


def zone_of(mid_depth: float) -> str:
    """Cartilage zone of an element layer whose mid-depth fraction (from the articular surface)
    is ``mid_depth`` (METHOD 4.4)."""
    return next(name for bound, name in ZONES if mid_depth <= bound)


def strain_peaks(driver) -> dict:
    """Largest maximum principal logarithmic strain (%) of the matrix per cartilage part and
    zone and per meniscus, and the largest fibril strain (%) per fibril family."""
    run = driver.run
    knee = run.knee
    prob = run.layout.problem
    prob.u.assign(run.solver.u)
    fields = prob.solid.fields(prob.u)
    eps = np.linalg.eigvalsh(fields.log_strain)[:, -1] * 100.0
    fractions = np.asarray(knee.spec.resolution.cartilage_fractions) if knee.spec else None
    out: dict = {"matrix_max_principal_strain_pct": {}, "fibril_strain_pct": {}}
    for part in CARTILAGE_PARTS:
        layers, _ = knee.layers[part]
        per_zone: dict[str, float] = {}
        n = layers.shape[0]
        fr = fractions if fractions is not None and len(fractions) == n + 1 else np.linspace(0.0, 1.0, n + 1)
        for k in range(n):
            z = zone_of(0.5 * (fr[k] + fr[k + 1]))
            per_zone[z] = max(per_zone.get(z, -np.inf), float(eps[layers[k]].max()))
        out["matrix_max_principal_strain_pct"][part] = per_zone
    for part in MENISCI:
        out["matrix_max_principal_strain_pct"][part] = {"all": float(eps[knee.mesh.element_sets[part]].max())}
    for fam in prob.families:
        report = getattr(fam, "report", None)
        if report is not None and fam is not prob.springs and fam is not run.layout.stops:
            for name, r in report().items():
                out["fibril_strain_pct"][name] = r["max_fibril_strain_pct"]
    return out


def instant_state(driver) -> dict:
    """The JSON-ready state of a driven instant (summary schema of DESIGN.md)."""
    run = driver.run
    lay = run.layout
    u = run.solver.u
    mu = driver.unbalanced_Nm()
    ext = np.array(driver.instant.knee_moment, dtype=float)
    arms = None
    muscle = np.zeros(3)
    try:
        arms = driver.lever_arms_m()
        muscle = sum((arms[n] * driver.forces_N[n] for n in arms), np.zeros(3))
    except Exception:  # the linearisation of a failed state is not worth losing the rest for
        arms = None
    # what the passive structures carry of the internal moment the external one calls for
    # ("external minus muscle" with both as internal moments), JCS components, N m
    passive = -ext - muscle
    return {
        "contact": run.contact(),
        "ligaments": run.ligaments(),
        "tibial_spines": run.tibial_spines(),
        "tibia_translation_mm": u[lay.translation_node("tibia")].tolist(),
        "tibia_rotation_deg": np.degrees(u[lay.rotation_node("tibia")]).tolist(),
        "patella": run.patella(),
        "unpaired_clearance": run.unpaired_clearance(),
        "passive_moment_Nm": dict(zip(("flexion", "adduction", "internal"), passive.tolist(), strict=True)),
        "muscle_moment_Nm": dict(zip(("flexion", "adduction", "internal"), np.asarray(muscle).tolist(), strict=True)),
        "unbalanced_Nm": mu.tolist(),
        "lever_arms_mm": {n: (1e3 * a).tolist() for n, a in arms.items()} if arms else {},
        "stabilization": run.stabilization(),
        "peaks": strain_peaks(driver),
    }
