"""A study's comparison figure: grouped bars, one group per instant and one bar per case, for the
quantities a comparison of gait cases shows (METHOD 7): the muscle groups, the ACL and the
patellar tendon, the medial, lateral and total tibiofemoral forces (N), their ratio and the
plateaus' contact areas (mm^2)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

# panel title -> (column or columns summed, unit)
PANELS: dict[str, tuple[tuple[str, ...], str]] = {
    "quadriceps": (("group quadriceps_N",), "N"),
    "lateral hamstrings": (("group lateral hamstrings_N",), "N"),
    "medial hamstrings": (("group medial hamstrings_N",), "N"),
    "gastrocnemius": (("group gastrocnemius_N",), "N"),
    "ACL": (("ligament ACL-am_N", "ligament ACL-pl_N"), "N"),
    "patellar tendon": (("ligament patellar-tendon_N",), "N"),
    "medial tibiofemoral": (("tf_medial force_N",), "N"),
    "lateral tibiofemoral": (("tf_lateral force_N",), "N"),
    "total tibiofemoral": (("tf total_N",), "N"),
    "medial / lateral": (("tf medial/lateral",), ""),
    "medial contact area": (("tf_medial area_mm2",), "mm²"),
    "lateral contact area": (("tf_lateral area_mm2",), "mm²"),
}


def _value(row: dict, columns: tuple[str, ...]) -> float:
    values = [row.get(c) for c in columns]
    return float(np.nan) if any(v is None for v in values) else float(sum(values))


def comparison_bars(rows: list[dict], path: str | Path, title: str) -> Path:
    """The comparison rows (``studies.comparison.comparison_rows``) as grouped bars; an instant
    that did not converge is drawn hatched."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cases = list(dict.fromkeys(r["case"] for r in rows))
    instants = sorted({r["stance_pct"] for r in rows})
    by = {(r["case"], r["stance_pct"]): r for r in rows}
    fig, axes = plt.subplots(3, 4, figsize=(15, 9.5), sharex=True)
    width = 0.8 / max(len(cases), 1)
    x = np.arange(len(instants))
    colours = plt.get_cmap("tab10")
    for ax, (panel, (columns, unit)) in zip(axes.ravel(), PANELS.items(), strict=True):
        for k, case in enumerate(cases):
            heights = [_value(by[(case, p)], columns) if (case, p) in by else np.nan for p in instants]
            converged = [bool(by[(case, p)]["converged"]) if (case, p) in by else True for p in instants]
            bars = ax.bar(x + (k - (len(cases) - 1) / 2) * width, heights, width, color=colours(k % 10), label=case)
            for bar, ok in zip(bars, converged, strict=True):
                if not ok:
                    bar.set_hatch("//")
                    bar.set_alpha(0.5)
        ax.set_title(panel, fontsize=10)
        ax.set_ylabel(unit)
        ax.set_xticks(x, [f"{p:g} %" for p in instants])
        ax.grid(axis="y", lw=0.3)
    axes[0, 0].legend(fontsize=8, loc="best")
    fig.suptitle(f"{title} (hatched: not converged)")
    fig.supxlabel("stance")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
