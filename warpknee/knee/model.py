"""The knee model: its mesh, bones, materials, fibril networks, ligaments and contact pairs
(METHOD section 4), built from the parametric geometry or read from meshes."""

from __future__ import annotations

import csv
import hashlib
import json
from dataclasses import dataclass, field, replace
from importlib import resources

import numpy as np

from warpknee.fe.builder import ProblemLayout, build_problem
from warpknee.fe.contact import ContactOptions
from warpknee.geometry.knee.assemble import assemble
from warpknee.geometry.knee.dimensions import GENERATOR_VERSION, RESOLUTIONS, KneeDimensions, KneeSpec
from warpknee.geometry.knee.parts import patella_frame
from warpknee.geometry.mesh import HexMesh, mirrored_quads
from warpknee.geometry.networks import MENISCUS_NETWORKS, Layered, cartilage_network, meniscus_network
from warpknee.model import NeoHookean
from warpknee.model.attachments import NodeTies
from warpknee.model.bodies import CARDAN, RigidBody
from warpknee.model.fibrils import HexFibrils, Membranes
from warpknee.model.jcs import KNEE_RIGHT
from warpknee.model.ligaments import BodyPoint, LigamentBundle
from warpknee.model.materials import Material, Ogden
from warpknee.model.stops import PlaneStop
from warpknee.model.tissues import TissueProperties

CARTILAGE_PARTS = (
    "femoral cartilage medial",
    "femoral cartilage lateral",
    "trochlear cartilage",
    "tibial cartilage medial",
    "tibial cartilage lateral",
    "patellar cartilage",
)
MENISCI = ("meniscus medial", "meniscus lateral")
# Surfaces that no contact pair keeps out of a part, but which a large enough motion could push
# into it: a tibia translated far forward reaches the distal trochlea, a patella far down its
# trochlea the condyles. Studies report how close they come (KneeRun.unpaired_clearance).
UNPAIRED = {
    "trochlear cartilage": (
        "tibial cartilage medial articular",
        "tibial cartilage lateral articular",
        "meniscus medial superior",
        "meniscus lateral superior",
    ),
    "femoral cartilage medial": ("patellar cartilage articular",),
    "femoral cartilage lateral": ("patellar cartilage articular",),
}


@dataclass
class ContactSpec:
    """A contact pair: the first surface is the slave; regions tag nodes of a surface."""

    name: str
    slave: str
    master: str
    modulus: float
    regions: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)  # surface -> region -> nodes


def load_ligaments(patella_centre: np.ndarray) -> list[LigamentBundle]:
    """The bundles of ``warpknee/data/ligaments.csv``; patella points move with the patella centre."""
    text = resources.files("warpknee.data").joinpath("ligaments.csv").read_text()
    rows = csv.DictReader(line for line in text.splitlines() if not line.startswith("#"))
    out = []
    for r in rows:
        ends = []
        for end in ("from", "to"):
            body = r[f"{end}_body"]
            at = np.array([float(r[f"{end}_{c}"]) for c in "xyz"])
            if body == "patella":
                at = at + patella_centre
            ends.append(BodyPoint(body, tuple(float(v) for v in at)))
        out.append(
            LigamentBundle(
                r["name"],
                ((ends[0], ends[1]),),
                float(r["stiffness"]),
                float(r["reference_strain"]),
                area_mm2=float(r["area"]),
            )
        )
    return out


@dataclass
class Knee:
    """A knee ready to be loaded: ``Knee.parametric("simplified" | "refined")``."""

    name: str
    mesh: HexMesh
    bodies: list[RigidBody]
    ligaments: list[LigamentBundle]
    materials: list[tuple[Material, np.ndarray]]
    contacts: list[ContactSpec]
    fibrils: list[HexFibrils] = field(default_factory=list)
    membranes: list[Membranes] = field(default_factory=list)
    spec: KneeSpec | None = None
    layers: dict = field(default_factory=dict)  # part -> (element layers (k, c), column normals)
    stops: list[PlaneStop] = field(default_factory=list)  # rigid stops between bones (the tibial spines)
    attachments: list[NodeTies] = field(default_factory=list)  # the menisci's meniscotibial ligaments
    side: str = "right"  # the limb: "left" is the mirror image of the right knee (Knee.mirrored)
    tissues: TissueProperties = field(default_factory=TissueProperties)  # relative to METHOD's

    @classmethod
    def parametric(
        cls,
        resolution: str = "simplified",
        dimensions: KneeDimensions | None = None,
        tissues: TissueProperties | None = None,
    ) -> Knee:
        """The embedded knee at a resolution (METHOD 4.2), deterministic from its dimensions;
        ``tissues``: its materials relative to METHOD's (default: METHOD's, the intact knee)."""
        if resolution not in RESOLUTIONS:
            raise ValueError(f"knee resolution {resolution!r}: expected one of {', '.join(RESOLUTIONS)}")
        spec = KneeSpec(RESOLUTIONS[resolution], dimensions or KneeDimensions())
        mesh, info = assemble(spec)
        return cls._from_parts(resolution, mesh, info, spec, tissues)

    def changed_dimensions(self) -> dict[str, float]:
        """The dimensions (mm, degrees) in which this knee differs from METHOD's defaults:
        empty for the built-in knee. Studies record them and resume only a run of the same knee."""
        if self.spec is None:
            return {}
        mine, default = self.spec.dimensions.to_dict(), KneeDimensions().to_dict()
        return {k: v for k, v in mine.items() if v != default[k]}

    def fingerprint(self, resolution: dict | None = None) -> str:
        """A short digest (12 hex digits) of everything this knee is built from: its resolution
        and every dimension, not only those that differ from the defaults, its tissue properties
        where they differ from METHOD's, and the generator's
        version, so that neither a default nor a shape changed between versions is taken for
        the same knee (a knee without a spec: its
        mesh). Studies resume only a checkpoint, and keep only an instant, of the same one.
        ``resolution`` (a ``Resolution.to_dict()``): the digest a knee of these dimensions has
        at that resolution instead, to tell whether a state of another mesh is of this knee."""
        if self.spec is not None:
            built = {
                "generator": GENERATOR_VERSION,
                "resolution": resolution or self.spec.resolution.to_dict(),
                "dimensions": self.spec.dimensions.to_dict(),
            }
            if self.side != "right":  # a right knee's digest is the one it had before knees had sides
                built["side"] = self.side
            if self.tissues.changed():  # so is an intact knee's: it had no tissue properties before
                built["tissues"] = self.tissues.to_dict()
            return hashlib.sha256(json.dumps(built, sort_keys=True).encode()).hexdigest()[:12]
        digest = hashlib.sha256(np.ascontiguousarray(self.mesh.points).tobytes())
        digest.update(np.ascontiguousarray(self.mesh.hexes).tobytes())
        return digest.hexdigest()[:12]

    @classmethod
    def _from_parts(
        cls, name: str, mesh: HexMesh, info: dict, spec: KneeSpec, tissues: TissueProperties | None = None
    ) -> Knee:
        d, res = spec.dimensions, spec.resolution
        centre, _, _ = patella_frame(d)
        ns = mesh.node_sets
        femur_nodes = np.concatenate([ns[f"{p} bone"] for p in CARTILAGE_PARTS[:3]])
        tibia_nodes = np.concatenate(
            [
                ns["tibial cartilage medial bone"],
                ns["tibial cartilage lateral bone"],
                ns["meniscus medial horn ends"],
                ns["meniscus lateral horn ends"],
            ]
        )
        bodies = [
            RigidBody("femur", (0.0, 0.0, 0.0), femur_nodes),
            RigidBody("tibia", (0.0, 0.0, 0.0), tibia_nodes, KNEE_RIGHT),
            RigidBody("patella", tuple(float(c) for c in centre), ns["patellar cartilage bone"], CARDAN),
        ]
        tissues = tissues or TissueProperties()
        materials, fibrils, membranes = _materials(mesh, info, res, tissues)
        e_cart = 10.0 if res.depth_dependent else 12.0
        contacts = []
        for side in ("medial", "lateral"):
            regions = {
                f"tibial cartilage {side} articular": {
                    "covered": ns[f"tibial plateau {side} covered"],
                    "uncovered": ns[f"tibial plateau {side} uncovered"],
                }
            }
            contacts += [
                ContactSpec(
                    f"tf_{side}",
                    f"tibial cartilage {side} articular",
                    f"femoral cartilage {side} articular",
                    e_cart,
                    regions,
                ),
                ContactSpec(f"fm_{side}", f"meniscus {side} superior", f"femoral cartilage {side} articular", 10.0),
                ContactSpec(f"mt_{side}", f"meniscus {side} inferior", f"tibial cartilage {side} articular", 10.0),
            ]
        contacts.append(ContactSpec("pf", "patellar cartilage articular", "trochlear cartilage articular", e_cart))
        if d.trochlea_distal_drop > 0.0:
            # a trochlea that runs down onto the condyles hands the patella over to them in
            # deep flexion (the patella then bears on the condyles' anterior surfaces), and
            # where it overlaps the condyles it comes within the menisci's reach: with the
            # tibia far forward their anterior horns meet it
            for side in ("medial", "lateral"):
                contacts.append(
                    ContactSpec(
                        f"pc_{side}", "patellar cartilage articular", f"femoral cartilage {side} articular", e_cart
                    )
                )
                contacts.append(
                    ContactSpec(f"tm_{side}", f"meniscus {side} superior", "trochlear cartilage articular", 10.0)
                )
        return cls(
            name,
            mesh,
            bodies,
            load_ligaments(centre),
            materials,
            contacts,
            fibrils,
            membranes,
            spec,
            info["layers"],
            tibial_spines(d),
            meniscotibial_ligaments(mesh),
            tissues=tissues,
        )

    def mirrored(self) -> Knee:
        """The other limb's knee: this one reflected through its sagittal plane (z -> -z) with
        everything that has a position or a direction (mesh, bodies' reference points and JCS,
        ligament insertions, fibril and membrane directions, layer normals, the spines' stops);
        materials, sets and contact pairs are the same. Solved under reflected loads it gives
        the same forces, pressures and areas, and the reflected motion."""
        flip = np.array([1.0, 1.0, -1.0])

        def point(p: BodyPoint) -> BodyPoint:
            return BodyPoint(p.body, tuple(float(v) for v in np.asarray(p.position) * flip))

        bodies = [
            replace(
                b,
                reference_point=tuple(float(v) for v in np.asarray(b.reference_point) * flip),
                rotation_axes=b.rotation_axes.mirrored(),
            )
            for b in self.bodies
        ]
        ligaments = [replace(lg, strands=tuple((point(a), point(b)) for a, b in lg.strands)) for lg in self.ligaments]
        fibrils = [f if f.directions is None else replace(f, directions=f.directions * flip) for f in self.fibrils]
        membranes = [
            replace(m, quads=mirrored_quads(m.quads), directions=None if m.directions is None else m.directions * flip)
            for m in self.membranes
        ]
        layers = {part: (k_c, np.asarray(normals) * flip) for part, (k_c, normals) in self.layers.items()}
        stops = [
            replace(st, centre=point(st.centre), normal=tuple(float(v) for v in np.asarray(st.normal) * flip))
            for st in self.stops
        ]
        return replace(
            self,
            mesh=self.mesh.mirrored(),
            bodies=bodies,
            ligaments=ligaments,
            fibrils=fibrils,
            membranes=membranes,
            layers=layers,
            stops=stops,
            side="left" if self.side == "right" else "right",
        )

    def for_side(self, side: str) -> Knee:
        """This knee for a limb: itself if it is that side's, else its mirror image."""
        if side not in ("right", "left"):
            raise ValueError(f"side = {side!r} must be right or left")
        return self if side == self.side else self.mirrored()

    def unpaired(self) -> dict[str, tuple[str, ...]]:
        """``UNPAIRED`` less the surfaces this knee's contact pairs do keep apart: {part:
        surfaces that could pass into it}."""
        paired = {(c.slave, c.master.removesuffix(" articular")) for c in self.contacts}
        out = {}
        for part, surfaces in UNPAIRED.items():
            left = tuple(s for s in surfaces if (s, part) not in paired)
            if left:
                out[part] = left
        return out

    def contact_list(self, options: ContactOptions | None = None) -> list:
        """Contact pairs in ``build_problem``'s form."""
        base = options or ContactOptions()
        out = []
        for c in self.contacts:
            opts = ContactOptions(**{**base.__dict__, "modulus": c.modulus})
            out.append((c.name, (c.slave, self.mesh.surfaces[c.slave]), (c.master, self.mesh.surfaces[c.master]), opts))
        return out

    def build(
        self,
        device: str = "cpu",
        body_fixed: dict | None = None,
        contact: ContactOptions | None = None,
        points: list[BodyPoint] | None = None,
        stabilization: dict | None = None,
        symmetric_tangent: bool = True,
        mean_dilatation: bool | float = True,
    ) -> ProblemLayout:
        """The FE problem of this knee. body_fixed: body name -> (translation axes, rotation
        indices) held or prescribed (the femur is always fixed); mean_dilatation: the
        hexahedron's share of the volumetric potential on the mean dilatation (True: the
        locking-free element, False: full integration, kernels/hex8.py)."""
        fixed = {"femur": ([0, 1, 2], [0, 1, 2])}
        fixed.update(body_fixed or {})
        return build_problem(
            self.mesh,
            self.materials,
            device,
            bodies=self.bodies,
            ligaments=self.ligaments,
            points=points,
            body_fixed=fixed,
            fibrils=self.fibrils,
            membranes=self.membranes,
            contact=self.contact_list(contact),
            body_springs=stabilization,
            symmetric_tangent=symmetric_tangent,
            mean_dilatation=mean_dilatation,
            stops=self.stops,
            ties=self.attachments,
        )

    def counts(self) -> dict:
        return {
            "elements": self.mesh.n_elements,
            "nodes": self.mesh.n_nodes,
            "parts": {p: int(len(self.mesh.element_sets[p])) for p in CARTILAGE_PARTS + MENISCI},
        }


# The meniscotibial (coronary) ligaments: short bands from the lower edge of each meniscus's
# periphery to the tibia's rim, modelled as linear springs of this stiffness per mm of rim. An
# estimate: a band ~3 mm high and ~4 mm long of the meniscal attachments' transverse modulus
# (5.4 MPa, Abraham et al. 2011) gives ~4 N/mm per mm. The lateral meniscus is the more
# mobile (looser capsular attachment, none at the popliteal hiatus): half of it. Without them
# the femur carries the menisci along as the tibia slides forward under load, and they stop
# bearing: 48 % of a 1,000 N compression on the reduced knee with them 59 % held rigidly.
MENISCOTIBIAL_N_PER_MM_OF_RIM = {"medial": 4.0, "lateral": 2.0}


def meniscotibial_ligaments(mesh: HexMesh) -> list[NodeTies]:
    """Each meniscus's rim nodes tied to the tibia, each with the stiffness of its share of the
    rim (half the distance to each neighbour)."""
    out = []
    for side in ("medial", "lateral"):
        nodes = mesh.node_sets.get(f"meniscus {side} rim")
        if nodes is None or len(nodes) == 0:
            continue
        x = mesh.points[nodes]
        gaps = np.linalg.norm(np.diff(x, axis=0), axis=1)
        share = 0.5 * (np.concatenate([[gaps[0]], gaps]) + np.concatenate([gaps, [gaps[-1]]]))
        out.append(NodeTies(f"meniscotibial {side}", "tibia", nodes, MENISCOTIBIAL_N_PER_MM_OF_RIM[side] * share))
    return out


# the tibial spines' contact with the notch walls: bone covered by a thin cartilage, so stiffer
# than a compartment's cartilage-on-cartilage contact (about 1,000 N/mm over a whole plateau)
# per unit area, over a small patch; 500 N/mm takes 200 N of shear in 0.5 mm
TIBIAL_SPINE_STIFFNESS_N_PER_MM = 500.0
TIBIAL_SPINE_TRANSITION_MM = 0.2  # penetration over which the push rises smoothly from zero


def tibial_spines(d: KneeDimensions) -> list[PlaneStop]:
    """The medial and lateral tibial spines (KneeDimensions.tibial_spine_*) as rigid stops on
    the tibia against the notch walls; none where their radius is 0."""
    r = d.tibial_spine_radius
    if r <= 0.0:
        return []
    wall = 0.5 * d.notch_width
    z = wall - d.tibial_spine_clearance - r
    if z < 0.0:
        raise ValueError(
            f"knee dimensions: tibial spines of radius {r} mm with {d.tibial_spine_clearance} mm "
            f"clearance do not fit a {d.notch_width} mm notch"
        )
    out = []
    for name, side in (("medial", -1.0), ("lateral", 1.0)):
        # the medial spine is pushed laterally by the medial condyle's inner face, and so on
        normal = (0.0, 0.0, -side)
        centre = BodyPoint("tibia", (0.0, -d.tibial_spine_depth, side * z))
        out.append(
            PlaneStop(
                f"tibial spine {name}",
                centre,
                r,
                normal,
                -wall,
                TIBIAL_SPINE_STIFFNESS_N_PER_MM,
                TIBIAL_SPINE_TRANSITION_MM,
            )
        )
    return out


def _materials(mesh: HexMesh, info: dict, res, tissues: TissueProperties) -> tuple[list, list, list]:
    """METHOD 4.3-4.4: simplified (isotropic neo-Hookean) or refined (depth-dependent Ogden
    matrix with fibril networks) cartilage; menisci neo-Hookean with stiffer horns and the
    resolution's fibril network; each tissue as ``tissues`` changes it."""
    es = mesh.element_sets
    materials: list[tuple[Material, np.ndarray]] = []
    fibrils: list[HexFibrils] = []
    membranes: list[Membranes] = []

    def cartilage(law: Material) -> Material:
        return tissues.matrix(law, "cartilage")

    def meniscus(law: Material) -> Material:
        return tissues.matrix(law, "menisci")

    for part in CARTILAGE_PARTS:
        if not res.depth_dependent:
            materials.append((cartilage(NeoHookean(E=12.0, nu=0.45)), es[part]))
            continue
        layers, normals = info["layers"][part]
        n_layers = layers.shape[0]
        fr = np.asarray(res.cartilage_fractions)
        mid = 0.5 * (fr[:-1] + fr[1:])  # element layer k's mid-depth from the articular surface
        for k in range(n_layers):
            materials.append((cartilage(Ogden(E=10.0 + 8.0 * mid[k], nu=0.49, alpha=2.0)), layers[k]))
        if res.fibrils:
            f, m = tissues.fibrils(*cartilage_network(mesh, Layered(layers, normals), name=part), "cartilage")
            fibrils += f
            membranes += m
    for part in MENISCI:
        materials.append((meniscus(NeoHookean(E=10.0, nu=0.45)), es[part]))
        materials.append((meniscus(NeoHookean(E=18.0, nu=0.45)), es[f"{part} horns"]))
        layers, _ = info["layers"][part]
        sup = mesh.surfaces[f"{part} superior"]
        inf = mesh.surfaces[f"{part} inferior"]
        h_top = _layer_thickness(mesh, layers[0])
        h_bot = _layer_thickness(mesh, layers[-1])
        f, m = meniscus_network(
            mesh,
            es[part],
            info["circumferential"][part],
            [0.0, 1.0, 0.0],
            [sup, inf],
            [h_top, h_bot],
            network=MENISCUS_NETWORKS[res.meniscus_network],
            name=part,
        )
        f, m = tissues.fibrils(f, m, "menisci")
        fibrils += f
        membranes += m
    return materials, fibrils, membranes


def _layer_thickness(mesh: HexMesh, elements: np.ndarray) -> np.ndarray:
    """Height (mm) of each element of a layer: its volume over its mean horizontal area."""
    x = mesh.points[mesh.hexes[elements]]
    top, bottom = x[:, 4:].mean(axis=1), x[:, :4].mean(axis=1)
    return np.abs(top - bottom)[:, 1] + 1e-9
