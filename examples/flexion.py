"""The knee alone flexed passively, with the ligament prestrain, a 20 N preload and the
quadriceps tone.

    python examples/flexion.py                     # 0 to 90 degrees in 15-degree levels
    python examples/flexion.py --model reduced

Writes runs/example-flexion-<model>/ and prints, per angle, the tibia's internal rotation, the
patellofemoral force and the moment the flexion needs.
"""

import argparse

import warpknee as wk


def main(
    model: str = "simplified", max_angle_deg: float = 90.0, step_deg: float = 15.0, out: str | None = None
) -> dict:
    summary = wk.run_study(
        "flexion",
        model=model,
        out=out or f"runs/example-flexion-{model}",
        max_angle_deg=max_angle_deg,
        step_deg=step_deg,
        maps_at=(),
        progress=lambda line: None,
    )
    for level in summary["levels"]:
        print(
            f"{level['flexion_deg']:5.1f} deg: tibia internal {level['tibia']['rotation_deg']['internal']:6.2f} deg, "
            f"patellofemoral {level['contact']['pf']['force_N']:6.1f} N, flexion moment "
            f"{level['flexion_moment_Nm']:6.2f} N m"
        )
    return summary


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="simplified", choices=("simplified", "refined", "reduced"))
    main(parser.parse_args().model)
