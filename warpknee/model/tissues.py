"""The knee's tissue properties relative to METHOD's (sections 4.3-4.4): the degraded materials
of the osteoarthritis study (METHOD 7: OA+E, OA+E+P, OA+M+C) and any sensitivity study. Moduli
in MPa; the scales are dimensionless."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from warpknee.model.fibrils import FibrilLaw, HexFibrils, Membranes
from warpknee.model.materials import Material


class TissueError(ValueError):
    """A tissue property out of range: ``field``, its ``value`` and ``reason``."""

    def __init__(self, field: str, value: object, reason: str) -> None:
        self.field, self.value, self.reason = field, value, reason
        super().__init__(f"tissue property {field} = {value!r}: {reason}")


SCALE_RANGE = (0.01, 100.0)
# a Poisson's ratio of 0 keeps METHOD's: the matrix laws are compressible hyperelastic ones
NU_RANGE = (0.0, 0.499)


@dataclass(frozen=True)
class TissueProperties:
    """Each tissue's moduli as a multiple of METHOD's and its Poisson's ratio (0: METHOD's).
    METHOD's values: cartilage matrix E 12 MPa, nu 0.45 (simplified knee) or E 10-18 MPa with
    depth, nu 0.49 (refined); cartilage fibrils E_L 280 MPa (refined); menisci E 10 MPa, horns
    18 MPa, nu 0.45, fibrils E_L 400 MPa (both resolutions)."""

    # of the cartilage matrix's Young's modulus, at every depth
    cartilage_E_scale: float = field(default=1.0, metadata={"range": SCALE_RANGE})
    # of the cartilage fibrils' modulus E_L (the refined knee's networks)
    cartilage_fibril_scale: float = field(default=1.0, metadata={"range": SCALE_RANGE})
    # the cartilage matrix's Poisson's ratio; 0: METHOD's (0.45 simplified, 0.49 refined)
    cartilage_nu: float = field(default=0.0, metadata={"range": NU_RANGE})
    # of the menisci's Young's moduli (body and horns)
    menisci_E_scale: float = field(default=1.0, metadata={"range": SCALE_RANGE})
    # of the menisci's fibrils' modulus E_L
    menisci_fibril_scale: float = field(default=1.0, metadata={"range": SCALE_RANGE})
    # the menisci's Poisson's ratio; 0: METHOD's (0.45)
    menisci_nu: float = field(default=0.0, metadata={"range": NU_RANGE})

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise TissueError(f.name, value, "expected a finite number")
            low, high = f.metadata["range"]
            if not low <= value <= high:
                raise TissueError(f.name, value, f"expected a number in [{low:g}, {high:g}]")

    def to_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def changed(self) -> dict[str, float]:
        """The properties that differ from METHOD's: empty for the intact knee."""
        default = TissueProperties().to_dict()
        return {k: v for k, v in self.to_dict().items() if v != default[k]}

    def matrix(self, material: Material, tissue: str) -> Material:
        """``material`` (METHOD's law of a cartilage or meniscus part) with this tissue's scale
        and Poisson's ratio; ``tissue``: "cartilage" or "menisci"."""
        scale, nu = self._of(tissue, "E_scale"), self._of(tissue, "nu")
        if scale == 1.0 and nu == 0.0:
            return material
        return dataclasses.replace(material, E=material.E * scale, nu=nu if nu > 0.0 else material.nu)

    def fibrils(self, families: list[HexFibrils], membranes: list[Membranes], tissue: str) -> tuple[list, list]:
        """The fibril families and membranes of ``tissue`` with their modulus scaled."""
        scale = self._of(tissue, "fibril_scale")
        if scale == 1.0:
            return families, membranes

        def law(old: FibrilLaw) -> FibrilLaw:
            return dataclasses.replace(old, modulus=old.modulus * scale)

        return (
            [dataclasses.replace(f, law=law(f.law)) for f in families],
            [dataclasses.replace(m, law=law(m.law)) for m in membranes],
        )

    def _of(self, tissue: str, what: str) -> float:
        if tissue not in ("cartilage", "menisci"):
            raise ValueError(f"tissue {tissue!r}: expected cartilage or menisci")
        return float(getattr(self, f"{tissue}_{what}"))
