"""Tables and figures of a stance study, drawn from its instant summaries."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.tri import Triangulation  # noqa: E402

from warpknee.gait.storage import format_storage  # noqa: E402
from warpknee.msk.muscles import muscle_table  # noqa: E402
from warpknee.report.figures import plateau_axis_label  # noqa: E402
from warpknee.report.tables import write_csv_atomic  # noqa: E402
from warpknee.store.atomic import write_atomic  # noqa: E402

CONTACT_KEYS = ("tf_medial", "tf_lateral", "pf")


def _with_body_weights(header: list[str], rows: list[list], forces: list[str], body_weight_N: float) -> tuple:
    """The table with a ``<name>_BW`` column after its force columns (N) for each name in
    ``forces`` (the column's name without ``_N``)."""
    index = [header.index(f) for f in forces]
    names = [f[:-2] if f.endswith("_N") else f for f in forces]
    header = header + [f"{n}_BW" for n in names]
    rows = [r + [r[i] / body_weight_N for i in index] for r in rows]
    return header, rows


def _write_table(out: Path, name: str, header: list[str], rows: list[list], title: str) -> dict[str, str]:
    """``name.csv`` and the same columns as ``name.sto`` (OpenSim Storage; its time column is
    the % of stance)."""
    csv_path = write_csv_atomic(out / f"{name}.csv", header, rows)
    values = [[math.nan if v is None else float(v) for v in r] for r in rows]
    text = format_storage(f"{title}; time is the % of stance", ["time"] + header[1:], values)
    sto_path = out / f"{name}.sto"
    write_atomic(sto_path, lambda tmp: Path(tmp).write_text(text))
    return {name: csv_path, f"{name}_sto": str(sto_path)}


def stance_tables(out: Path, instants: list[dict], body_weight_N: float) -> dict[str, str]:
    """muscles, ligaments and contact (forces in N and BW, areas mm², pressures MPa, the plateaus'
    centres of pressure in the tibia frame, mm), each as CSV and OpenSim Storage, and
    instants.csv (iterations, unbalanced moments, passive moments, tibial translation, wall
    time), one row per instant."""
    out = Path(out) / "tables"
    ok = [i for i in instants if i.get("contact")]
    tables = {}
    muscles = sorted({m for i in instants for m in i["muscles"]}, key=list(muscle_table()).index)
    header = ["stance_pct"] + [f"{m}_N" for m in muscles]
    rows = [[i["stance_pct"]] + [i["muscles"].get(m, 0.0) for m in muscles] for i in instants]
    header, rows = _with_body_weights(header, rows, header[1:], body_weight_N)
    tables.update(_write_table(out, "muscles", header, rows, "warpknee muscle forces"))
    bundles = sorted({b for i in ok for b in i["ligaments"]})
    header = ["stance_pct"] + [f"{b}_N" for b in bundles]
    rows = [[i["stance_pct"]] + [i["ligaments"][b] for b in bundles] for i in ok]
    header, rows = _with_body_weights(header, rows, header[1:], body_weight_N)
    tables.update(_write_table(out, "ligaments", header, rows, "warpknee ligament forces"))
    fields = ("force_N", "covered_N", "uncovered_N", "area_mm2", "peak_MPa", "mean_MPa")
    header = ["stance_pct"] + [f"{k}_{f}" for k in CONTACT_KEYS for f in fields] + ["menisci_share"]
    header += [f"{k}_cop_{axis}_mm" for k in CONTACT_KEYS[:2] for axis in "xyz"]
    rows = [
        [i["stance_pct"]]
        + [i["contact"][k][f] for k in CONTACT_KEYS for f in fields]
        + [i["contact"]["menisci_share"]]
        + [c for k in CONTACT_KEYS[:2] for c in (i["contact"][k].get("cop_mm") or [None] * 3)]
        for i in ok
    ]
    forces = [f"{k}_{f}" for k in CONTACT_KEYS for f in fields[:3]]
    header, rows = _with_body_weights(header, rows, forces, body_weight_N)
    tables.update(_write_table(out, "contact", header, rows, "warpknee contact per compartment"))
    header = [
        "stance_pct",
        "converged",
        "iterations",
        "max_unbalanced_Nm",
        "passive_flexion_Nm",
        "passive_adduction_Nm",
        "passive_internal_Nm",
        "tibia_x_mm",
        "tibia_y_mm",
        "tibia_z_mm",
        "wall_time_s",
    ]
    rows = []
    for i in instants:
        pm = i.get("passive_moment_Nm") or {}
        t = i.get("tibia_translation_mm") or [None] * 3
        rows.append(
            [
                i["stance_pct"],
                i["converged"],
                i["iterations"],
                i["max_unbalanced_Nm"],
                pm.get("flexion"),
                pm.get("adduction"),
                pm.get("internal"),
                *t,
                i["wall_time_s"],
            ]
        )
    tables["instants"] = write_csv_atomic(out / "instants.csv", header, rows)
    return tables


def stance_figures(out: Path, instants: list[dict], meta: dict) -> dict[str, str]:
    """Curves across stance: muscle forces by group, ligament forces, contact forces (medial /
    lateral, covered / uncovered, patellofemoral), contact areas, peak and mean pressures."""
    fig_dir = Path(out) / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    ok = [i for i in instants if i.get("contact")]
    if not ok:
        return {}
    x = [i["stance_pct"] for i in ok]
    bw = meta["body_weight_N"]
    title = f"{meta['cohort']} cohort, {meta['mode']} mode, {meta['model']} knee"
    paths = {}

    table = muscle_table()
    groups = sorted({table[m].group for i in ok for m in i["muscles"]})
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    colours = plt.get_cmap("tab20")
    for k, g in enumerate(groups):
        total = [sum(f for m, f in i["muscles"].items() if table[m].group == g) / bw for i in ok]
        ax.plot(x, total, "o-", color=colours(k % 20), label=g)
    ax.set(xlabel="stance (%)", ylabel="muscle force (BW)", title=f"Muscle forces by group\n{title}", xlim=(-2, 102))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    paths["muscles"] = _save(fig, fig_dir / "muscle_forces.png")

    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    for b in sorted(ok[0]["ligaments"]):
        ax.plot(x, [i["ligaments"][b] for i in ok], "o-", label=b)
    ax.set(xlabel="stance (%)", ylabel="bundle force (N)", title=f"Ligament forces\n{title}", xlim=(-2, 102))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    paths["ligaments"] = _save(fig, fig_dir / "ligament_forces.png")

    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5))
    c = [i["contact"] for i in ok]
    for side in ("medial", "lateral"):
        k = f"tf_{side}"
        axes[0, 0].plot(x, [ci[k]["force_N"] / bw for ci in c], "o-", label=f"{side} total")
        axes[0, 0].plot(x, [ci[k]["covered_N"] / bw for ci in c], "s--", label=f"{side} covered (menisci)")
        axes[0, 0].plot(x, [ci[k]["uncovered_N"] / bw for ci in c], "^:", label=f"{side} uncovered")
    axes[0, 0].plot(x, [ci["pf"]["force_N"] / bw for ci in c], "o-", color="k", label="patellofemoral")
    axes[0, 0].set_ylabel("contact force (BW)")
    for k, label in (("tf_medial", "medial"), ("tf_lateral", "lateral"), ("pf", "patellofemoral")):
        axes[0, 1].plot(x, [ci[k]["area_mm2"] for ci in c], "o-", label=label)
        axes[1, 0].plot(x, [ci[k]["peak_MPa"] for ci in c], "o-", label=label)
        axes[1, 1].plot(x, [ci[k]["mean_MPa"] for ci in c], "o-", label=label)
    axes[0, 1].set_ylabel("contact area (mm²)")
    axes[1, 0].set_ylabel("peak pressure (MPa)")
    axes[1, 1].set_ylabel("mean pressure (MPa)")
    for ax in axes.ravel():
        ax.set_xlabel("stance (%)")
        ax.set_xlim(-2, 102)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"Contact across stance, {title}")
    paths["contact"] = _save(fig, fig_dir / "contact.png")
    return paths


def cartilage_strain_map(driver, path: str | Path, title: str) -> Path:
    """Largest maximum principal logarithmic strain (%) through the tibial cartilage's
    thickness, per column, seen from above (X anterior up, Z right: lateral on a right knee)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    run = driver.run
    prob = run.layout.problem
    prob.u.assign(run.solver.u)
    eps = np.linalg.eigvalsh(prob.solid.fields(prob.u).log_strain)[:, -1] * 100.0
    mesh = run.knee.mesh
    fig, ax = plt.subplots(figsize=(7.5, 4.6))
    data, vmax = [], 1e-9
    for side in ("medial", "lateral"):
        layers, _ = run.knee.layers[f"tibial cartilage {side}"]  # (layers, columns) element ids
        column = eps[layers].max(axis=0)
        centre = mesh.points[mesh.hexes[layers[0]]].mean(axis=1)
        data.append((centre, column))
        vmax = max(vmax, float(column.max()))
    for centre, column in data:
        tri = Triangulation(centre[:, 2], centre[:, 0])
        im = ax.tripcolor(tri, column, shading="gouraud", cmap="viridis", vmin=0.0, vmax=vmax)
    ax.set_aspect("equal")
    ax.set(xlabel=plateau_axis_label(run.knee.side), ylabel="X, posterior - anterior (mm)", title=title)
    fig.colorbar(im, ax=ax, label="max principal strain (%)")
    return _save(fig, path)


def _save(fig, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)
