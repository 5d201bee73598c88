"""Arguments and helpers the ``warpknee`` commands share: the knee and its dimensions, the
configuration file and ``--set``, instants and job counts. Nothing here imports the FE stack
until a command runs."""

from __future__ import annotations

import argparse
import os
from dataclasses import replace
from pathlib import Path

import tomllib

MODELS = ("simplified", "refined")  # the built-in knee's resolutions, whose meshes ship in meshes/
# and the 3 mm knee that solves in about a minute an instant, to check a pipeline (not for results)
KNEES = (*MODELS, "reduced")  # warpknee.geometry.knee.dimensions.RESOLUTIONS


def add_model_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--model",
        choices=KNEES,
        default="simplified",
        help="the built-in knee's resolution: simplified (the default), refined, or reduced (3 mm "
        "elements, to check a pipeline quickly; not for results)",
    )


def add_dimension_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--dimension",
        action="append",
        type=dimension,
        default=[],
        metavar="NAME=VALUE",
        help="change one of the parametric knee's dimensions (mm or degrees; repeatable), "
        "e.g. --dimension medial_slope_deg=5 (names: docs/knee.md)",
    )


def add_config_options(parser: argparse.ArgumentParser, command: str) -> None:
    parser.add_argument(
        "--config",
        default=None,
        metavar="FILE.toml",
        help=f"numerics and modelling choices (`warpknee config show {command}` lists them; docs/configuration.md)",
    )
    parser.add_argument(
        "--set",
        action="append",
        type=setting,
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="one setting of the configuration, over the file's (repeatable; VALUE in TOML, "
        "e.g. --set instant.adduction=passive or --set knee_run.path_rtol=0)",
    )


def dimension(text: str) -> tuple[str, float]:
    """``NAME=VALUE`` of ``--dimension``: a field of KneeDimensions (mm or degrees) and a number."""
    from dataclasses import fields

    from warpknee.geometry.knee.dimensions import KneeDimensions

    name, sep, value = text.partition("=")
    known = [f.name for f in fields(KneeDimensions)]
    if not sep:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    name = name.strip()
    if name not in known:
        raise argparse.ArgumentTypeError(f"unknown knee dimension {name!r}; known: {', '.join(known)}")
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"knee dimension {name}: expected a number, got {value!r}") from None
    return name, number


def setting(text: str) -> tuple[str, str, object]:
    """``SECTION.KEY=VALUE`` of ``--set``: VALUE is read as TOML (a bare word as a string)."""
    key, sep, value = text.partition("=")
    section, dot, name = key.strip().partition(".")
    if not sep or not dot or not section or not name:
        raise argparse.ArgumentTypeError(f"expected SECTION.KEY=VALUE, got {text!r}")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()  # a bare word: instant.adduction=passive
    return section, name.strip(), parsed


def configuration(command: str, args: argparse.Namespace):
    """The run's configuration: the defaults, ``--config``'s file, then ``--set``'s settings."""
    from warpknee.deck.options_table import read_options
    from warpknee.deck.reader import Table
    from warpknee.studies.configuration import SECTIONS, load_configuration

    config = load_configuration(command, args.config)
    for section, name, value in args.set:
        if section not in SECTIONS[command]:
            known = ", ".join(SECTIONS[command])
            raise ValueError(f"--set {section}.{name}: warpknee {command} has no section {section!r} ({known})")
        cls, _ = SECTIONS[command][section]
        table = Table("--set", section, {name: value})
        config = config.with_values(section, **{name: getattr(read_options(cls, table, config[section]), name)})
    return config


def knee_configuration(command: str, args: argparse.Namespace):
    """A knee command's configuration (``configuration``), with ``--device`` over
    ``knee_run.device`` and the device resolved; Warp is started first."""
    from warpknee.fe.device import init_warp, resolve_device

    init_warp()
    config = configuration(command, args)
    device = args.device if args.device is not None else config["knee_run"].device
    return config.with_values("knee_run", device=resolve_device(device))


def dimensions_of(config, args: argparse.Namespace):
    """The knee's dimensions: the configuration's ``[dimensions]`` with ``--dimension``'s changes."""
    return _changed(config["dimensions"], args.dimension)


def _changed(dimensions, changes: list[tuple[str, float]] | None):
    """``dimensions`` with ``--dimension``'s ``changes``; a value out of range names the option."""
    changes = dict(changes or [])
    try:
        return replace(dimensions, **changes)
    except ValueError as exc:
        field = getattr(exc, "field", None)
        if field in changes:
            raise ValueError(f"--dimension {field}={changes[field]:g}: {exc.reason}") from None
        raise


def knee(model: str, dimensions=None, tissues=None):
    """The built-in knee at a resolution, with ``dimensions`` (a KneeDimensions) and ``tissues``
    (a TissueProperties) or the defaults."""
    from warpknee.knee.model import Knee

    return Knee.parametric(model, dimensions, tissues)


def configured_knee(config, args: argparse.Namespace):
    """The built-in knee ``--model`` with the configuration's dimensions (and ``--dimension``'s
    changes) and tissues."""
    return knee(args.model, dimensions_of(config, args), config["tissues"])


def knee_with_changes(model: str, changes: list[tuple[str, float]] | None = None):
    """The built-in knee at a resolution, with ``changes`` (name, value) to its dimensions."""
    from warpknee.geometry.knee.dimensions import KneeDimensions

    return knee(model, _changed(KneeDimensions(), changes))


def jobs(text: str) -> int | str:
    if text == "auto":
        return text
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number of processes or 'auto', got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected at least 1 process, got {value}")
    return value


def instants(text: str | None) -> list[float] | None:
    if not text:
        return None
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(f"--instants {text!r}: expected comma-separated numbers, e.g. 0,25,50") from None


def check_output_folder(out: str) -> None:
    """``--out``: a folder, or one that can be made; refused now, before any work, if it is a
    file or lies where this user cannot write. Nothing is created here."""
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    existing = path
    while not existing.exists():  # the nearest folder that exists is the one written into
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(f"--out {out}: {existing} is a file, so no folder can be made under it")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ValueError(f"--out {out}: {existing} is not writable")
