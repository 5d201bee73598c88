"""Figures of the knee studies (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

from warpknee.report.frames import in_tibia_frame

matplotlib.use("Agg")


import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.tri import Triangulation  # noqa: E402


def plateau_pressure_map(run, path: str | Path, title: str) -> Path:
    """Both tibial plateaus seen from above (X anterior up, Z right: lateral on a right knee), contact pressure
    (MPa) from femur and menisci together, on the plateau's own triangles. The deformed plateau
    is drawn in the tibia's frame (its rigid motion taken back), so that a flexed knee's plateau
    is seen from above too, not edge-on in the femur's frame."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh = run.knee.mesh
    fig, ax = plt.subplots(figsize=(7.5, 4.6))
    vmax = 1e-9
    data = []
    for side in ("medial", "lateral"):
        nodes, pressure, _ = run.plateau_pressure(side)
        quads = mesh.surfaces[f"tibial cartilage {side} articular"]
        local = np.searchsorted(nodes, quads)
        tri = np.concatenate([local[:, [0, 1, 2]], local[:, [0, 2, 3]]])
        x = in_tibia_frame(run, nodes)
        data.append((x, tri, pressure))
        vmax = max(vmax, float(pressure.max()))
    for x, tri, pressure in data:
        t = Triangulation(x[:, 2], x[:, 0], tri)
        im = ax.tripcolor(t, pressure, shading="gouraud", cmap="inferno", vmin=0.0, vmax=vmax)
        ax.triplot(t, color="0.6", lw=0.1)
    ax.set_aspect("equal")
    ax.set_xlabel(plateau_axis_label(run.knee.side))
    ax.set_ylabel("X, posterior - anterior (mm)")
    ax.set_title(title)
    fig.colorbar(im, ax=ax, label="contact pressure (MPa)")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def curves(levels: list[dict], x_key: str, x_label: str, path: str | Path, title: str) -> Path:
    """Contact force per compartment, menisci share, contact area and peak pressure against the
    study's load or angle."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    x = [lv[x_key] for lv in levels]
    fig, axes = plt.subplots(2, 2, figsize=(9.5, 7))
    for key, label in (("tf_medial", "medial"), ("tf_lateral", "lateral"), ("pf", "patellofemoral")):
        axes[0, 0].plot(x, [lv["contact"][key]["force_N"] for lv in levels], "o-", label=label)
        axes[1, 0].plot(x, [lv["contact"][key]["area_mm2"] for lv in levels], "o-", label=label)
        axes[1, 1].plot(x, [lv["contact"][key]["peak_MPa"] for lv in levels], "o-", label=label)
    axes[0, 1].plot(x, [100 * lv["contact"]["menisci_share"] for lv in levels], "o-", color="C3")
    for ax, ylabel in zip(
        axes.ravel(),
        ("contact force (N)", "menisci share of tibial load (%)", "contact area (mm²)", "peak pressure (MPa)"),
        strict=True,
    ):
        ax.set_xlabel(x_label)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0, 0].legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def pressure_maps(run, folder: str | Path, tag: str, title: str) -> dict[str, str]:
    """The plateau pressure map (matplotlib, ``plateau_pressure_<tag>.png``) and, with pyvista
    installed, its 3-D rendering (``plateau_pressure_<tag>_3d.png``); figure name -> path."""
    from warpknee.report import render  # pyvista is optional and slow to import

    folder = Path(folder)
    out = {f"pressure_map_{tag}": str(plateau_pressure_map(run, folder / f"plateau_pressure_{tag}.png", title))}
    if render.available():
        path = render.plateau_pressure_render(run, folder / f"plateau_pressure_{tag}_3d.png", title)
        out[f"pressure_render_{tag}"] = str(path)
    return out


def laxity_chart(summary: dict, path: str | Path, title: str) -> Path:
    """A laxity study's motions against flexion: the drawer tests (mm) on the left, the varus,
    valgus and rotation tests (degrees) on the right, one line per test."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, (left, right) = plt.subplots(1, 2, figsize=(10.0, 4.0))
    names = [t["test"] for t in summary["angles"][0]["tests"]] if summary["angles"] else []
    for name in names:
        points = [
            (a["flexion_deg"], t["motion"])
            for a in summary["angles"]
            for t in a["tests"]
            if t["test"] == name and t.get("reached")
        ]
        if not points:
            continue
        x, y = zip(*points, strict=True)
        ax = left if "drawer" in name else right
        ax.plot(x, y, "o-", label=name)
    left.set_ylabel("translation along the force (mm)")
    right.set_ylabel("rotation in the moment's sense (deg)")
    for ax in (left, right):
        ax.set_xlabel("flexion (deg)")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def muscle_study_chart(summary: dict, path: str | Path, title: str) -> Path:
    """A muscle study against the group's force, one line per flexion angle: the flexion moment
    (N m), the ACL's force (both bundles, N), the tibia's internal rotation (deg) and its
    anterior translation (mm) from the unloaded state."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(2, 2, figsize=(10.0, 7.0), sharex=True)
    panels = (
        ("flexion moment (N m)", lambda lv: lv["flexion_moment_Nm"]),
        ("ACL force (N)", lambda lv: lv["ligaments_N"].get("ACL-am", 0.0) + lv["ligaments_N"].get("ACL-pl", 0.0)),
        ("internal rotation (deg)", lambda lv: lv["tibia_rotation_deg"]["internal"]),
        ("anterior translation (mm)", lambda lv: lv["tibia_translation_mm"][0]),
    )
    for entry in summary["angles"]:
        reached = [lv for lv in entry["levels"] if lv["reached"]]
        if not reached:
            continue
        x = [0.0] + [lv["force_N"] for lv in reached]
        for ax, (label, value) in zip(axes.ravel(), panels, strict=True):
            ax.plot(x, [0.0] + [value(lv) for lv in reached], "o-", label=f"{entry['flexion_deg']:g} deg")
            ax.set_ylabel(label)
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("group force (N)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def validation_chart(rows: list[dict], path: str | Path, title: str) -> Path:
    """Each validation criterion's measured value against its published range, on an axis
    scaled per criterion, (value - low) / (high - low): the grey band from 0 to 1 is the range;
    a value far outside sits at the axis' edge as an arrow."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lo, hi = -3.0, 4.0
    fig, ax = plt.subplots(figsize=(9.0, 0.45 * len(rows) + 1.4))
    ax.axvspan(0.0, 1.0, color="0.88", zorder=0)
    for i, r in enumerate(rows):
        if r["value"] is None:
            ax.text(0.5, i, "not reached", va="center", ha="center", fontsize=8)
            continue
        x = (r["value"] - r["low"]) / (r["high"] - r["low"])
        shown = min(max(x, lo), hi)
        marker = "o" if shown == x else ("<" if x < lo else ">")
        ax.plot([shown], [i], marker, color="tab:green" if r["holds"] else "tab:red")
        number = f"{r['value']:,.0f}" if abs(r["value"]) >= 100.0 else f"{r['value']:.3g}"
        ax.annotate(
            f"{number} {r['unit']}",
            (shown, i),
            xytext=(6 if shown < hi - 0.5 else -60, 4),
            textcoords="offset points",
            fontsize=7,
        )
    ax.set_yticks(range(len(rows)), [f"{r['name']} at {r['load_N']:,.0f} N" for r in rows], fontsize=7)
    ax.set_xlim(lo - 0.2, hi + 0.2)
    ax.set_xlabel("(measured − low) / (high − low) of the published range (grey)", fontsize=8)
    ax.invert_yaxis()
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plateau_axis_label(side: str) -> str:
    """The plateau maps' horizontal axis: Z, towards the subject's right, seen from above."""
    return "Z, medial - lateral (mm)" if side == "right" else "Z, lateral - medial (mm)"
