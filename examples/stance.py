"""The main job from Python: muscle forces and the knee's response at instants of stance.

    python examples/stance.py                     # heel strike and mid-stance, simplified knee
    python examples/stance.py --model reduced     # the 3 mm knee: a quick check of the pipeline

Writes runs/example-stance-<model>/ (summary.json, tables/, fields/, figures/) and prints each
instant's quadriceps force and tibiofemoral contact.
"""

import argparse

import warpknee as wk


def main(model: str = "simplified", instants: tuple[float, ...] = (0.0, 50.0), out: str | None = None) -> dict:
    summary = wk.run_study(
        "stance",
        model=model,
        out=out or f"runs/example-stance-{model}",
        instants=list(instants),
        mode="global",
        jobs=1,
        progress=lambda line: None,
    )
    for instant in summary["instants"]:
        quadriceps = sum(instant["muscles"].get(m, 0.0) for m in ("RF", "VIM", "VL", "VMO"))
        medial, lateral = (instant["contact"][f"tf_{side}"]["force_N"] for side in ("medial", "lateral"))
        print(
            f"{instant['stance_pct']:5.1f} % of stance: converged {instant['converged']}, quadriceps "
            f"{quadriceps:6.1f} N, tibiofemoral medial {medial:6.1f} N, lateral {lateral:6.1f} N"
        )
    return summary


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="simplified", choices=("simplified", "refined", "reduced"))
    main(parser.parse_args().model)
