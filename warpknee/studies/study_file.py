"""A study file (TOML): a base and named cases, each an ordinary stance run in its own folder
(docs/studies.md). A case overrides any of the base's cohort, model, instants, configuration
sections (``instant``, ``knee_run``, ``optimization``, ``dimensions``, ``tissues``: the sections
of ``warpknee config show stance``) and gait changes (offsets and scales of the cohort's
columns at every instant), and may start from another case's solution (``start_from``).

    [study]
    name = "oa"
    title = "Normal against severe-OA gait"

    [base]
    cohort = "normal"
    model = "simplified"
    instants = [5, 50]

    [[case]]
    name = "normal"

    [[case]]
    name = "OA+E"
    cohort = "severe-oa"
    tissues = { cartilage_E_scale = 0.75, cartilage_fibril_scale = 0.75 }

Each case is compared with another (``compare_to``, in ``[base]`` or a case; by default the
first case), which does not change what it solves. Every error names the file, the key and the
value, before anything is solved."""

from __future__ import annotations

import dataclasses
import hashlib
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from warpknee.deck.errors import DeckError
from warpknee.deck.options_table import options_as_toml_values, read_options
from warpknee.deck.reader import Table, read_toml_file
from warpknee.gait.changes import GaitChanges
from warpknee.gait.cohort import BUILTIN, CohortError, MissingInstantError, load_cohort
from warpknee.geometry.knee.dimensions import RESOLUTIONS
from warpknee.studies.configuration import SECTIONS, Configuration, default_configuration

# the six instants of METHOD 7
SIX_INSTANTS = (0.0, 5.0, 25.0, 50.0, 75.0, 100.0)
# a case's folder name: its name with anything but letters, digits, '.', '+', '-' and '_' as '_'
_UNSAFE = re.compile(r"[^A-Za-z0-9.+_-]+")
# what does not change a case's results: where it runs and which of its instants are asked for
NOT_IDENTITY = ("instants",)


@dataclass
class Case:
    """One case of a study: a stance run of ``model`` with ``cohort`` (a built-in name or a
    cohort file's absolute path) changed by ``gait``, at ``instants`` (stance %), under
    ``configuration`` (the stance sections), started from the case ``start_from``'s solution."""

    name: str
    cohort: str
    model: str
    instants: tuple[float, ...]
    configuration: Configuration
    gait: GaitChanges = field(default_factory=GaitChanges)
    start_from: str | None = None

    @property
    def folder_name(self) -> str:
        return _UNSAFE.sub("_", self.name).strip("_") or "case"

    def identity(self) -> dict[str, Any]:
        """What the case's results depend on, as plain values: two cases with the same identity
        solve the same equations (a folder holding one is resumed only by the other). Of the
        configuration, the settings that differ from their defaults (a setting a later version
        adds leaves the cases of an earlier one as they were), less the knee's device: the
        numbers do not depend on it."""
        record = self.to_dict()
        for key in NOT_IDENTITY:
            record.pop(key)
        defaults = {name: options_as_toml_values(obj) for name, obj in default_configuration("stance").sections.items()}
        changed = {
            section: {k: v for k, v in values.items() if v != defaults[section].get(k) and k != "device"}
            for section, values in record["configuration"].items()
        }
        record["configuration"] = {section: values for section, values in changed.items() if values}
        if self.cohort not in BUILTIN:  # a file: its contents, not its path
            record["cohort_sha256"] = hashlib.sha256(Path(self.cohort).read_bytes()).hexdigest()
        return record

    def to_dict(self) -> dict[str, Any]:
        """The case as plain values (JSON, and what a worker process or a Dask task is sent)."""
        return {
            "name": self.name,
            "cohort": self.cohort,
            "model": self.model,
            "instants": list(self.instants),
            "configuration": {name: options_as_toml_values(obj) for name, obj in self.configuration.sections.items()},
            "gait": self.gait.to_dict(),
            "start_from": self.start_from,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Case:
        """The case ``to_dict`` wrote."""
        config = default_configuration("stance")
        sections = {
            name: read_options(SECTIONS["stance"][name][0], Table("(case)", name, values), config[name])
            for name, values in data["configuration"].items()
        }
        return cls(
            data["name"],
            data["cohort"],
            data["model"],
            tuple(float(p) for p in data["instants"]),
            Configuration("stance", sections),
            GaitChanges(dict(data["gait"]["offsets"]), dict(data["gait"]["scales"])),
            data.get("start_from"),
        )


# the studies shipped with warpknee (warpknee/data/studies), run as ``warpknee study NAME``
BUILTIN_STUDIES = ("oa", "adduction", "gastrocnemius", "refinement")


def builtin_study_text(name: str) -> str:
    """The study file of the built-in study ``name`` (``BUILTIN_STUDIES``)."""
    if name not in BUILTIN_STUDIES:
        raise ValueError(f"no built-in study {name!r}: expected one of {', '.join(BUILTIN_STUDIES)}")
    return resources.files("warpknee.data").joinpath("studies", f"{name}.toml").read_text()


def read_builtin_study(name: str) -> Study:
    """The built-in study ``name``, read as any study file."""
    builtin_study_text(name)  # a clear error for an unknown name
    with resources.as_file(resources.files("warpknee.data").joinpath("studies", f"{name}.toml")) as path:
        return read_study(path)


@dataclass
class Study:
    """A study file read: its name, title, description, file and cases, in the file's order;
    ``compare_to``: the case each case's differences are taken from (name -> name; a case
    compared with nothing, as the first by default, is not in it)."""

    name: str
    title: str
    description: str
    file: str
    cases: list[Case]
    compare_to: dict[str, str] = field(default_factory=dict)

    def case(self, name: str) -> Case:
        for c in self.cases:
            if c.name == name:
                return c
        raise KeyError(f"{self.file}: no case {name!r} (cases: {', '.join(c.name for c in self.cases)})")

    def at_instants(self, instants: tuple[float, ...]) -> Study:
        """This study with every case at ``instants`` (stance %), each checked in its cohort."""
        cases = []
        for c in self.cases:
            cohort = c.gait.apply(load_cohort(c.cohort))
            for pct in instants:
                cohort.instant(pct)  # MissingInstantError names the cohort and what it has
            cases.append(dataclasses.replace(c, instants=tuple(float(p) for p in instants)))
        return dataclasses.replace(self, cases=cases)

    def waves(self) -> list[list[Case]]:
        """The cases in rounds: each round's cases start from none of the cases of its own or
        a later round (a case with ``start_from`` runs after the case it starts from)."""
        done: set[str] = set()
        left = list(self.cases)
        out = []
        while left:
            wave = [c for c in left if c.start_from is None or c.start_from in done]
            if not wave:  # the rest start from each other: a cycle, which read_study refuses
                break
            out.append(wave)
            done.update(c.name for c in wave)
            left = [c for c in left if c.name not in done]
        return out


def read_study(path: str | Path) -> Study:
    """The study file at ``path``; a bad key or value is an error naming the file, the key and
    the value, and every case's cohort and instants are checked before anything is solved."""
    path = Path(path)
    root = read_toml_file(path, "study file")
    file = root.file
    head = root.table("study", {})
    name = head.string("name", path.stem)
    title = head.string("title", name)
    description = head.string("description", "")
    base_table = root.table("base", {})
    base = _case(base_table, None, path.parent, "base")
    tables = root.tables("case")
    if not tables:
        raise DeckError(file, "case", None, "a study needs at least one [[case]]")
    cases = [_case(t, base, path.parent) for t in tables]
    names = [c.name for c in cases]
    compare_to = _compare_to(base_table, tables, names)
    for i, c in enumerate(cases):
        if c.name in names[:i]:
            raise DeckError(file, f"case[{i}].name", c.name, "two cases of this name")
        folders = [o.folder_name for o in cases[:i]]
        if c.folder_name in folders:
            other = cases[folders.index(c.folder_name)].name
            raise DeckError(file, f"case[{i}].name", c.name, f"its folder {c.folder_name!r} is case {other!r}'s")
    for i, c in enumerate(cases):
        if c.start_from is None:
            continue
        if c.start_from not in names or c.start_from == c.name:
            raise DeckError(file, f"case[{i}].start_from", c.start_from, f"not another case ({', '.join(names)})")
        if c.configuration["instant"].mode != cases[names.index(c.start_from)].configuration["instant"].mode:
            raise DeckError(file, f"case[{i}].start_from", c.start_from, "a case of another mode")
        if c.model == cases[names.index(c.start_from)].model:
            raise DeckError(
                file, f"case[{i}].start_from", c.start_from, "a case of the same model (start from another mesh)"
            )
    root.finish()
    study = Study(name, title, description, file, cases, compare_to)
    if sum(len(w) for w in study.waves()) != len(cases):
        raise DeckError(file, "case", None, "the cases' start_from form a cycle")
    return study


def _compare_to(base: Table, tables: list[Table], names: list[str]) -> dict[str, str]:
    """Each case's ``compare_to`` (its own, the base's, or the first case), checked to name a
    case; a case is not compared with itself."""
    default = base.string("compare_to", names[0])
    if default not in names:
        raise base.error("compare_to", f"{default!r} is not a case ({', '.join(names)})")
    out = {}
    for table, name in zip(tables, names, strict=True):
        other = table.string("compare_to", default)
        if other not in names:
            raise table.error("compare_to", f"{other!r} is not a case ({', '.join(names)})")
        if other != name:
            out[name] = other
    return out


def _case(table: Table, base: Case | None, folder: Path, name: str | None = None) -> Case:
    """A ``[base]`` (``base`` None) or ``[[case]]`` table over the base's values."""
    name = name or table.string("name")
    cohort = table.string("cohort", base.cohort if base else "normal")
    if table.has("cohort") and cohort not in BUILTIN:
        cohort = str((folder / cohort).resolve())
    model = table.string("model", base.model if base else "simplified", choices=tuple(RESOLUTIONS))
    if table.has("instants"):
        values = table.raw("instants")
        if (
            not isinstance(values, list)
            or not values
            or any(isinstance(v, bool) or not isinstance(v, int | float) for v in values)
        ):
            raise table.error("instants", "expected a list of stance percentages")
        instants = tuple(float(v) for v in values)
    else:
        instants = base.instants if base else SIX_INSTANTS
    config = base.configuration if base else default_configuration("stance")
    sections = dict(config.sections)
    for section, (cls, _) in SECTIONS["stance"].items():
        if table.has(section):
            sections[section] = read_options(cls, table.table(section), sections[section])
    gait = _gait(table, base.gait if base else GaitChanges())
    start_from = table.string("start_from", None) if table.has("start_from") else None
    if base is None and start_from is not None:
        raise table.error("start_from", "the base starts from nothing: give start_from in a [[case]]")
    case = Case(name, cohort, model, instants, Configuration("stance", sections), gait, start_from)
    try:
        changed = gait.apply(load_cohort(cohort))
        for pct in instants:
            changed.instant(pct)
    except (CohortError, MissingInstantError) as exc:
        raise table.error("cohort" if table.has("cohort") else "instants", str(exc)) from None
    return case


def _gait(table: Table, base: GaitChanges) -> GaitChanges:
    if not table.has("gait"):
        return base
    gait = table.table("gait")
    parts = {}
    for kind in ("offsets", "scales"):
        values = dict(getattr(base, kind))
        if gait.has(kind):
            sub = gait.table(kind)
            for column, _ in sub.items():
                values[column] = sub.number(column)
        parts[kind] = values
    try:
        return GaitChanges(parts["offsets"], parts["scales"])
    except CohortError as exc:
        raise table.error("gait", str(exc)) from None
