"""The knee's tissue properties (``TissueProperties``): METHOD's by default, leaving the knee and
its identity as they were; scaled, each tissue's laws change and nothing else, the knee is
another knee to resume and to start from; out of range, refused by name."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from warpknee.deck.errors import DeckError
from warpknee.geometry.knee.assemble import assemble
from warpknee.geometry.knee.dimensions import GENERATOR_VERSION, RESOLUTIONS, KneeDimensions, KneeSpec
from warpknee.knee.model import CARTILAGE_PARTS, MENISCI, Knee
from warpknee.knee.transfer import StartState
from warpknee.model.tissues import TissueError, TissueProperties
from warpknee.studies.configuration import load_configuration

# the reduced mesh with the refined knee's laws: depth-dependent cartilage with fibril networks
LAYERED = replace(RESOLUTIONS["reduced"], name="reduced-layered", fibrils=True, depth_dependent=True)
OA_M_C = TissueProperties(cartilage_E_scale=0.75, cartilage_nu=0.45, menisci_E_scale=0.75, menisci_nu=0.35)


def _knee(tissues: TissueProperties | None = None, resolution=LAYERED) -> Knee:
    spec = KneeSpec(resolution, KneeDimensions())
    mesh, info = assemble(spec)
    return Knee._from_parts(resolution.name, mesh, info, spec, tissues)


@pytest.fixture(scope="module")
def intact() -> Knee:
    return _knee()


def _tissue_of(knee: Knee, elements: np.ndarray) -> str:
    sets = knee.mesh.element_sets
    if np.isin(elements, np.concatenate([sets[p] for p in CARTILAGE_PARTS])).all():
        return "cartilage"
    assert np.isin(elements, np.concatenate([sets[p] for p in MENISCI] + [sets[f"{p} horns"] for p in MENISCI])).all()
    return "menisci"


def test_method_tissues_leave_the_knee_and_its_fingerprint_as_they_were(intact):
    same = _knee(TissueProperties())
    assert TissueProperties().changed() == {} and intact.tissues == TissueProperties()
    assert same.fingerprint() == intact.fingerprint()
    # an intact knee's digest is the one it had before knees had tissue properties, so that the
    # runs of earlier versions still resume
    built = {"generator": GENERATOR_VERSION, "resolution": LAYERED.to_dict(), "dimensions": KneeDimensions().to_dict()}
    assert intact.fingerprint() == hashlib.sha256(json.dumps(built, sort_keys=True).encode()).hexdigest()[:12]
    for (a, ea), (b, eb) in zip(intact.materials, same.materials, strict=True):
        assert a == b and np.array_equal(ea, eb)


def test_scaled_tissues_change_each_law_and_nothing_else(intact):
    tissues = replace(OA_M_C, cartilage_fibril_scale=0.75, menisci_fibril_scale=0.5)
    oa = _knee(tissues)
    nus = {"cartilage": (0.49, 0.45), "menisci": (0.45, 0.35)}  # METHOD's, then the case's
    for (a, ea), (b, eb) in zip(intact.materials, oa.materials, strict=True):
        assert np.array_equal(ea, eb) and type(a) is type(b)
        tissue = _tissue_of(intact, ea)
        assert np.allclose(np.asarray(b.E) / np.asarray(a.E), 0.75), tissue
        assert (a.nu, b.nu) == nus[tissue], tissue
    assert len(oa.fibrils) == len(intact.fibrils) and len(oa.membranes) == len(intact.membranes)
    scale = {"cartilage": 0.75, "menisci": 0.5}
    for a, b in [*zip(intact.fibrils, oa.fibrils, strict=True), *zip(intact.membranes, oa.membranes, strict=True)]:
        tissue = "menisci" if a.name.startswith("meniscus") else "cartilage"
        assert b.law.modulus == pytest.approx(scale[tissue] * a.law.modulus), a.name
        assert b.law.transition_strain == a.law.transition_strain
    assert any(f.name.startswith("meniscus") for f in oa.fibrils) and any(
        not f.name.startswith("meniscus") for f in oa.fibrils
    )
    # the rest of the knee is the same knee
    assert np.array_equal(oa.mesh.points, intact.mesh.points) and oa.mesh.n_elements == intact.mesh.n_elements
    assert [(c.name, c.modulus) for c in oa.contacts] == [(c.name, c.modulus) for c in intact.contacts]
    assert oa.fingerprint() != intact.fingerprint() and oa.mirrored().tissues == tissues
    assert tissues.changed() == {
        "cartilage_E_scale": 0.75,
        "cartilage_fibril_scale": 0.75,
        "cartilage_nu": 0.45,
        "menisci_E_scale": 0.75,
        "menisci_fibril_scale": 0.5,
        "menisci_nu": 0.35,
    }


def test_the_simplified_laws_take_the_cartilage_ratio_too():
    intact, oa = _knee(resolution=RESOLUTIONS["reduced"]), _knee(OA_M_C, RESOLUTIONS["reduced"])
    for (a, ea), (b, _) in zip(intact.materials, oa.materials, strict=True):
        expected = 0.45 if _tissue_of(intact, ea) == "cartilage" else 0.35
        assert (a.nu, b.nu) == (0.45, expected) and float(b.E) == pytest.approx(0.75 * float(a.E))


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"cartilage_E_scale": 0.0}, "cartilage_E_scale = 0.0: expected a number in [0.01, 100]"),
        ({"menisci_nu": 0.5}, "menisci_nu = 0.5: expected a number in [0, 0.499]"),
        ({"cartilage_fibril_scale": float("nan")}, "cartilage_fibril_scale = nan: expected a finite number"),
        ({"cartilage_nu": True}, "cartilage_nu = True: expected a finite number"),
    ],
)
def test_a_tissue_property_out_of_range_is_refused_by_name(change, words):
    with pytest.raises(TissueError) as caught:
        TissueProperties(**change)
    assert words in str(caught.value) and caught.value.field == next(iter(change))


def test_a_configuration_file_sets_the_tissues_and_names_a_bad_value(tmp_path: Path):
    good = tmp_path / "oa.toml"
    good.write_text("[tissues]\ncartilage_E_scale = 0.75\ncartilage_nu = 0.45\n")
    config = load_configuration("stance", good)
    assert config["tissues"] == TissueProperties(cartilage_E_scale=0.75, cartilage_nu=0.45)
    bad = tmp_path / "bad.toml"
    bad.write_text("[tissues]\nmenisci_E_scale = -1.0\n")
    with pytest.raises(DeckError, match=r"bad.toml.*menisci_E_scale.*-1.0.*\[0.01, 100\]"):
        load_configuration("validate", bad)


def test_a_state_of_a_degraded_knee_does_not_start_the_intact_one(intact):
    """A state keeps the tissues it was solved with; another knee's is refused with each
    property that differs (a state kept before states had tissues is of the intact knee)."""
    info = {
        "model": "reduced-layered",
        "dimensions": KneeDimensions().to_dict(),
        "tissues": OA_M_C.to_dict(),
    }
    with pytest.raises(ValueError, match=r"other dimensions or tissues: cartilage_E_scale 0.75 \(here 1.0\)"):
        StartState(Path("oa.state.npz"), {}, info).check_knee(intact)
    older = {k: v for k, v in info.items() if k != "tissues"}
    StartState(Path("old.state.npz"), {}, older).check_knee(intact)  # the intact knee: accepted
    with pytest.raises(ValueError, match=r"menisci_nu 0.0 \(here 0.35\)"):
        StartState(Path("old.state.npz"), {}, older).check_knee(_knee(OA_M_C))
