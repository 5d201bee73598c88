"""OpenSim ExternalLoads files (``.xml``): which force columns of a ground-reaction file act on
which body."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path


class ExternalLoadsError(ValueError):
    """A bad ExternalLoads file: the message names the file and the element."""


@dataclass(frozen=True)
class ExternalForce:
    """One ``<ExternalForce>``: the force columns are ``force_identifier`` + x, y, z."""

    name: str
    applied_to_body: str
    force_expressed_in_body: str
    force_identifier: str

    def force_columns(self) -> tuple[str, str, str]:
        return tuple(f"{self.force_identifier}{axis}" for axis in "xyz")


@dataclass(frozen=True)
class ExternalLoads:
    forces: tuple[ExternalForce, ...]
    datafile: str  # as written in the file: relative to the file's own folder
    source: str

    def on_bodies(self, bodies: tuple[str, ...]) -> list[ExternalForce]:
        return [f for f in self.forces if f.applied_to_body in bodies]


def _text(element: ET.Element, tag: str, default: str = "") -> str:
    child = element.find(tag)
    return (child.text or "").strip() if child is not None and child.text else default


def read_xml(path: Path, error: type[ValueError]) -> ET.Element:
    """The root element of an OpenSim XML file; ``error`` (a ValueError) names the file."""
    try:
        return ET.parse(path).getroot()
    except FileNotFoundError:
        raise error(f"{path}: no such file") from None
    except ET.ParseError as exc:
        raise error(f"{path}: not XML ({exc})") from None


def read_external_loads(path: str | Path) -> ExternalLoads:
    path = Path(path)
    root = read_xml(path, ExternalLoadsError)
    loads = root if root.tag == "ExternalLoads" else root.find("ExternalLoads")
    if loads is None:
        raise ExternalLoadsError(f"{path}: no <ExternalLoads> element (not an OpenSim ExternalLoads file)")
    forces = []
    for element in loads.iter("ExternalForce"):
        name = element.get("name", "")
        body = _text(element, "applied_to_body")
        identifier = _text(element, "force_identifier")
        if not body or not identifier:
            missing = "applied_to_body" if not body else "force_identifier"
            raise ExternalLoadsError(f"{path}: <ExternalForce name={name!r}> has no <{missing}>")
        forces.append(ExternalForce(name, body, _text(element, "force_expressed_in_body", "ground"), identifier))
    if not forces:
        raise ExternalLoadsError(f"{path}: no <ExternalForce> elements")
    return ExternalLoads(tuple(forces), _text(loads, "datafile"), str(path))
