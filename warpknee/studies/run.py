"""``wk.run_study(name, ...)``: the studies by name, as the command line runs them."""

from __future__ import annotations

from dataclasses import asdict, fields
from pathlib import Path

from warpknee.knee.model import Knee
from warpknee.studies.compression import run_compression
from warpknee.studies.configuration import load_configuration
from warpknee.studies.flexion import run_flexion
from warpknee.studies.laxity import run_laxity
from warpknee.studies.stance import run_stance
from warpknee.studies.study_file import BUILTIN_STUDIES, read_builtin_study, read_study
from warpknee.studies.study_run import run_study_file

STUDIES = ("stance", "compression", "flexion", "laxity")


def run_study(
    name: str, model: str = "simplified", out: str | Path | None = None, config: str | Path | None = None, **options
) -> dict:
    """Run a study on the built-in knee ``model`` and return its summary (also in
    ``out/summary.json``). ``config``: a configuration file (docs/configuration.md) whose sections
    set the run's options. Keywords, over the file's values:

    - stance: cohort ("normal"), instants (the six), mode and device (the configuration's), and
      ``run_stance``'s resume, jobs, figures, verbose, start_from, progress;
    - compression: max_force_N, levels (and the other ``CompressionPlan`` fields), device, and
      ``run_compression``'s resume, verbose, start_from, progress;
    - flexion: max_angle_deg, step_deg (and the other ``FlexionPlan`` fields), device, as compression;
    - laxity: angles_deg, drawer_N, varus_valgus_Nm, rotation_Nm (the ``LaxityPlan`` fields),
      device, and ``run_laxity``'s progress;
    - a built-in study of cases (oa, adduction, gastrocnemius, refinement) or a study file
      ("my.toml"): instants (every case's), and ``run_study_file``'s jobs, scheduler, progress,
      figures, verbose; its model and configuration come from the file.
    """
    if name in BUILTIN_STUDIES or str(name).endswith(".toml"):
        if config is not None or model != "simplified":
            raise ValueError(
                f"study {name!r}: a study of cases takes its model and configuration from its file "
                "(warpknee study show NAME for a copy to change)"
            )
        study = read_builtin_study(name) if name in BUILTIN_STUDIES else read_study(name)
        if "instants" in options:
            study = study.at_instants(tuple(float(p) for p in options.pop("instants")))
        return run_study_file(study, out, **options)
    if name not in STUDIES:
        known = ", ".join((*STUDIES, *BUILTIN_STUDIES))
        raise ValueError(f"unknown study {name!r}: expected one of {known}, or a study file (.toml)")
    configuration = load_configuration(name, config)
    if "device" in options:
        configuration = configuration.with_values("knee_run", device=options.pop("device"))
    knee = Knee.parametric(model, configuration["dimensions"], configuration["tissues"])
    source = configuration.source
    if name == "stance":
        if "mode" in options:
            configuration = configuration.with_values("instant", mode=options.pop("mode"))
        opts = configuration.driver_options()
        cohort = options.pop("cohort", "normal")
        out = out or f"runs/stance-{Path(str(cohort)).stem}-{opts.mode}-{model}"
        return run_stance(knee, cohort, options.pop("instants", None), out, opts, config_source=source, **options)
    plan_fields = {f.name for f in fields(configuration[name])}
    plan = {k: options.pop(k) for k in list(options) if k in plan_fields}
    configuration = configuration.with_values(name, **plan)
    if name == "laxity":
        return run_laxity(
            knee,
            out or f"runs/laxity-{model}",
            configuration["laxity"],
            configuration["knee_run"],
            config_source=source,
            **options,
        )
    runner = run_compression if name == "compression" else run_flexion
    return runner(
        knee,
        out or f"runs/{name}-{model}",
        **asdict(configuration[name]),
        options=configuration["knee_run"],
        config_source=source,
        **options,
    )
