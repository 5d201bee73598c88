"""A run's configuration: the options dataclasses of a command, from their defaults, a
``--config FILE.toml`` and the command line, in that order. Each TOML section is one dataclass
(``SECTIONS``); every summary.json keeps the resolved configuration (``Configuration.record``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from warpknee.deck.errors import DeckError
from warpknee.deck.options_table import field_comments, options_as_toml_values, read_options, toml_key, toml_value
from warpknee.deck.reader import Table, read_toml_file
from warpknee.geometry.knee.dimensions import KneeDimensions
from warpknee.instant.options import DriverOptions
from warpknee.knee.options import KneeRunOptions
from warpknee.model.tissues import TissueProperties
from warpknee.msk.optimize import OptimizationOptions
from warpknee.studies.compression import CompressionPlan
from warpknee.studies.flexion import FlexionPlan
from warpknee.studies.laxity import LaxityPlan
from warpknee.studies.muscle import MusclePlan

# section -> (options dataclass, what it holds), per command
SECTIONS: dict[str, dict[str, tuple[type, str]]] = {
    "stance": {
        "instant": (DriverOptions, "the iteration at one instant and how the knee's angles are taken"),
        "knee_run": (KneeRunOptions, "the knee's FE solve: solver, tolerances, contact, loads"),
        "optimization": (OptimizationOptions, "changes to the muscle optimisation"),
        "dimensions": (KneeDimensions, "the parametric knee's dimensions (mm, degrees)"),
        "tissues": (TissueProperties, "the tissues' moduli and Poisson's ratios relative to METHOD's"),
    },
    "compression": {
        "compression": (CompressionPlan, "the load levels"),
        "knee_run": (KneeRunOptions, "the knee's FE solve: solver, tolerances, contact, loads"),
        "dimensions": (KneeDimensions, "the parametric knee's dimensions (mm, degrees)"),
        "tissues": (TissueProperties, "the tissues' moduli and Poisson's ratios relative to METHOD's"),
    },
    "flexion": {
        "flexion": (FlexionPlan, "the flexion levels"),
        "knee_run": (KneeRunOptions, "the knee's FE solve: solver, tolerances, contact, loads"),
        "dimensions": (KneeDimensions, "the parametric knee's dimensions (mm, degrees)"),
        "tissues": (TissueProperties, "the tissues' moduli and Poisson's ratios relative to METHOD's"),
    },
    "laxity": {
        "laxity": (LaxityPlan, "the laxity tests: flexion angles and loads"),
        "knee_run": (KneeRunOptions, "the knee's FE solve: solver, tolerances, contact, loads"),
        "dimensions": (KneeDimensions, "the parametric knee's dimensions (mm, degrees)"),
        "tissues": (TissueProperties, "the tissues' moduli and Poisson's ratios relative to METHOD's"),
    },
    "muscle": {
        "muscle": (MusclePlan, "the muscle study: the group, its force levels, the angles and the variant"),
        "knee_run": (KneeRunOptions, "the knee's FE solve: solver, tolerances, contact, loads"),
        "dimensions": (KneeDimensions, "the parametric knee's dimensions (mm, degrees)"),
        "tissues": (TissueProperties, "the tissues' moduli and Poisson's ratios relative to METHOD's"),
    },
    # the experiments fix the loads (warpknee/data/validation.json)
    "validate": {
        "knee_run": (KneeRunOptions, "the knee's FE solve: solver, tolerances, contact, loads"),
        "dimensions": (KneeDimensions, "the parametric knee's dimensions (mm, degrees)"),
        "tissues": (TissueProperties, "the tissues' moduli and Poisson's ratios relative to METHOD's"),
    },
}
COMMANDS = tuple(SECTIONS)


@dataclasses.dataclass
class Configuration:
    """The options of one command's run, by section; ``source`` the file they were read from."""

    command: str
    sections: dict[str, Any]
    source: str | None = None

    def __getitem__(self, section: str) -> Any:
        return self.sections[section]

    def with_values(self, section: str, **values: Any) -> Configuration:
        """This configuration with fields of ``section`` set (the command line's flags)."""
        changed = dict(self.sections)
        changed[section] = dataclasses.replace(changed[section], **values)
        return dataclasses.replace(self, sections=changed)

    def driver_options(self) -> DriverOptions:
        """A stance run's options: ``instant`` with ``knee_run`` and ``optimization`` in it."""
        return dataclasses.replace(self["instant"], run=self["knee_run"], optimization=self["optimization"])

    def record(self) -> dict:
        """The resolved configuration as plain values, for summary.json."""
        return {
            "command": self.command,
            "source": self.source,
            **{name: options_as_toml_values(obj) for name, obj in self.sections.items()},
        }

    def toml(self, comments: bool = True) -> str:
        """The configuration as a TOML file a run can take back (``--config``), each setting
        with its comment from the dataclass."""
        lines = [f"# warpknee {self.command}: configuration" + (f" (from {self.source})" if self.source else "")]
        for name, obj in self.sections.items():
            cls, about = SECTIONS[self.command][name]
            notes = field_comments(cls) if comments else {}
            lines += ["", f"[{name}]  # {about} ({cls.__name__})"]
            for key, value in options_as_toml_values(obj).items():
                if comments and notes.get(key):
                    lines.append(f"# {notes[key]}")
                lines.append(f"{toml_key(key)} = {toml_value(value)}")
        return "\n".join(lines) + "\n"


def default_configuration(command: str) -> Configuration:
    """Every section of ``command`` at its defaults."""
    if command not in SECTIONS:
        raise ValueError(f"no configuration for {command!r}: expected one of {', '.join(COMMANDS)}")
    return Configuration(command, {name: cls() for name, (cls, _) in SECTIONS[command].items()})


def load_configuration(command: str, path: str | Path | None = None) -> Configuration:
    """``command``'s configuration: its defaults with what the TOML file at ``path`` sets. A
    section or key the command does not have, or a value of the wrong type, is an error naming
    the file, the key and the value."""
    config = default_configuration(command)
    if path is None:
        return config
    root = read_toml_file(path, "configuration file")
    file = root.file
    sections = dict(config.sections)
    for name, value in root.items():
        if name not in SECTIONS[command]:
            known = ", ".join(f"[{s}]" for s in SECTIONS[command])
            raise DeckError(file, name, value, f"not a section of warpknee {command}'s configuration ({known})")
        cls, _ = SECTIONS[command][name]
        sections[name] = read_options(cls, Table(file, name, value), sections[name])
    return Configuration(command, sections, file)
