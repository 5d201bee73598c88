"""The knee alone under axial compression at full extension, level by level.

    python examples/compression.py                 # 0 to 1,000 N in four levels, simplified knee
    python examples/compression.py --model reduced

Writes runs/example-compression-<model>/ and prints, per level, the tibiofemoral force per
compartment, the menisci's share of it and the peak pressures.
"""

import argparse

import warpknee as wk


def main(model: str = "simplified", max_force_N: float = 1000.0, levels: int = 4, out: str | None = None) -> dict:
    summary = wk.run_study(
        "compression",
        model=model,
        out=out or f"runs/example-compression-{model}",
        max_force_N=max_force_N,
        levels=levels,
        maps_at=(),
        progress=lambda line: None,
    )
    for level in summary["levels"]:
        c = level["contact"]
        print(
            f"{level['axial_force_N']:7.0f} N: medial {c['tf_medial']['force_N']:6.1f} N, lateral "
            f"{c['tf_lateral']['force_N']:6.1f} N, menisci {100 * c['menisci_share']:4.1f} %, peaks "
            f"{c['tf_medial']['peak_MPa']:.1f} / {c['tf_lateral']['peak_MPa']:.1f} MPa"
        )
    return summary


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="simplified", choices=("simplified", "refined", "reduced"))
    main(parser.parse_args().model)
