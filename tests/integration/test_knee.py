"""The parametric knee: geometry invariants of both resolutions and a reduced compression
study that must obey the statics of the tibia."""

import json

import numpy as np
import pytest
from helpers import ROOT, reduced_knee

from warpknee.geometry.knee.assemble import assemble
from warpknee.geometry.knee.dimensions import RESOLUTIONS, KneeDimensions, KneeSpec
from warpknee.knee.inspect import inspect
from warpknee.knee.model import CARTILAGE_PARTS, MENISCI, Knee

REDUCED = RESOLUTIONS["reduced"]  # the tests' knee: 3 mm elements


@pytest.fixture(scope="module")
def simplified():
    return Knee.parametric("simplified")


def test_simplified_knee_geometry(simplified):
    """METHOD 4.2: >= 5,000 hexahedra, positive Jacobians, watertight parts, two layers through
    the cartilage, no initial penetration beyond 0.05 mm between any contact surfaces."""
    r = inspect(simplified)
    assert r["elements"] >= 5000
    assert r["non_positive_jacobians"] == 0 and r["min_scaled_jacobian"] > 0.1
    for name, part in r["parts"].items():
        assert part["open_edges"] == 0, name
    for name in CARTILAGE_PARTS:
        assert len(r["parts"][name]["layer_fractions"]) == 2
    for name, c in r["contact"].items():
        assert c["largest_penetration_mm"] <= 0.05, name
    # the joint space closes to the clearance where femur and tibia face each other
    assert 0.0 < r["contact"]["tf_medial"]["smallest_gap_mm"] < 0.2
    # parts no contact pair keeps apart start well apart (the distal trochlea and the tibia)
    assert r["unpaired_clearance"]["smallest_mm"] > 2.0, r["unpaired_clearance"]


def test_inspect_reports_each_meniscus_column_and_its_thinnest_layer(simplified):
    """A meniscus's thickness range and thinnest element layer, against its node columns: the
    menisci are swept upwards in vertical columns of equal layers, so a node column's height is
    its nodes' span in y, an element column's the mean of its four corner columns', and its
    thinnest layer that over the layer count."""
    r = inspect(simplified)
    m = simplified.mesh
    layers = RESOLUTIONS["simplified"].meniscus_layers
    for name in MENISCI:
        hexes = m.hexes[m.element_sets[name]]
        nodes = np.unique(hexes)
        _, column = np.unique(np.round(m.points[nodes][:, [0, 2]], 9), axis=0, return_inverse=True)
        column = column.ravel()
        y = m.points[nodes, 1]
        low, high = np.full(column.max() + 1, np.inf), np.full(column.max() + 1, -np.inf)
        np.minimum.at(low, column, y)
        np.maximum.at(high, column, y)
        node_height = np.zeros(m.n_nodes)
        node_height[nodes] = (high - low)[column]
        element_height = node_height[hexes[:, :4]].mean(axis=1)  # the bottom face's corners
        part = r["parts"][name]
        assert part["thickness_mm"]["min"] == pytest.approx(element_height.min(), abs=1e-9), name
        assert part["thickness_mm"]["max"] == pytest.approx(element_height.max(), abs=1e-9), name
        assert part["thinnest_layer_mm"] == pytest.approx(element_height.min() / layers, abs=1e-9), name
    # the femur leaves the default knee's medial meniscus above the 0.3 mm floor of
    # parts.meniscus everywhere (its inner edge, where the femur comes within 0.4 mm of the
    # plateau, is 0.42 mm high); on a deeper medial plateau (sagittal radius 80 mm, 2.5 mm deep)
    # the anterior condyle presses it down to that floor, the sheet that stopped the refined
    # compression short of 2,000 N
    assert r["parts"]["meniscus medial"]["thickness_mm"]["min"] > 0.4
    deep = inspect(Knee.parametric("simplified", KneeDimensions(medial_sagittal_radius=80.0)))
    assert 0.3 <= deep["parts"]["meniscus medial"]["thickness_mm"]["min"] < 0.35


def test_menisci_are_congruent_with_the_condyles(simplified):
    """METHOD 4.2: at full extension the condyles touch meniscus and exposed cartilage
    together. Straight up from each node of a meniscus's top, the femoral articular surface lies
    within twice the clearance (the facets' chord error) wherever the femur comes closer to the
    meniscus's base than the lowest peripheral height (the horn ends'); a straight wedge left
    half the lateral meniscus's top over 1.8 mm below the femur. The menisci cover the plateau's
    periphery as in published anatomy (about 60 % medially, 80 % laterally)."""
    from warpknee.geometry.raycast import ray_distances

    m, d = simplified.mesh, simplified.spec.dimensions
    for side in ("medial", "lateral"):
        femur = m.surfaces[f"femoral cartilage {side} articular"]
        nodes = np.unique(m.surfaces[f"meniscus {side} superior"])
        up = ray_distances(m.points, femur, m.points[nodes], np.array([[0.0, 1.0, 0.0]]), max_distance=20.0)
        hexes = m.hexes[m.element_sets[f"meniscus {side}"]]
        column = {}
        for n in np.unique(hexes):
            key = tuple(np.round(m.points[n, [0, 2]], 9))
            low, high = column.get(key, (np.inf, -np.inf))
            column[key] = (min(low, m.points[n, 1]), max(high, m.points[n, 1]))
        height = np.array([np.subtract(*column[tuple(np.round(m.points[n, [0, 2]], 9))][::-1]) for n in nodes])
        within_reach = np.isfinite(up) & (up + height < d.horn_end_height)
        assert within_reach.sum() > 0.15 * len(nodes), side
        assert np.all(up[within_reach] < 2.0 * d.clearance + 0.05), (side, np.max(up[within_reach]))
        cov = set(m.node_sets[f"tibial plateau {side} covered"].tolist())
        plateau = np.unique(m.surfaces[f"tibial cartilage {side} articular"])
        share = np.mean([n in cov for n in plateau])
        assert (0.5 < share < 0.7) if side == "medial" else (0.7 < share < 0.9), (side, share)


def test_the_medial_horns_reach_their_roots_under_the_notch(simplified):
    """The medial meniscus's horns run on from the C's ends to roots ``medial_horn_root_z`` from
    the midplane, under the intercondylar notch: nothing of the medial condyle lies straight
    above their tied end faces, where without the roots (the horns ending with the C) it does,
    and the horns' elements are as sound as the rest of the meniscus."""
    from warpknee.geometry.quality import scaled_jacobians
    from warpknee.geometry.raycast import ray_distances

    up = np.array([[0.0, 1.0, 0.0]])

    def condyle_above(knee: Knee) -> np.ndarray:
        m = knee.mesh
        ends = m.points[m.node_sets["meniscus medial horn ends"]]
        return np.isfinite(ray_distances(m.points, m.surfaces["femoral cartilage medial articular"], ends, up))

    m, d = simplified.mesh, simplified.spec.dimensions
    ends = m.points[m.node_sets["meniscus medial horn ends"]]
    assert np.allclose(ends[:, 2], -d.medial_horn_root_z, atol=1e-9)
    assert np.all(np.abs(ends[:, 2]) < 0.5 * d.notch_width)
    assert not condyle_above(simplified).any()
    assert condyle_above(reduced_knee(medial_horn_root_z=40.0)).any()
    assert not condyle_above(reduced_knee()).any()
    assert scaled_jacobians(m, m.element_sets["meniscus medial"]).min() > 0.3


@pytest.mark.slow
def test_refined_knee_geometry():
    """>= 50,000 hexahedra, six layers with zone boundaries at 15 % and 37.5 % of the depth."""
    knee = Knee.parametric("refined")
    r = inspect(knee)
    assert r["elements"] >= 50000 and r["non_positive_jacobians"] == 0
    for name in CARTILAGE_PARTS:
        fr = np.cumsum(r["parts"][name]["layer_fractions"])
        assert fr[1] == pytest.approx(0.15, abs=0.01) and fr[3] == pytest.approx(0.375, abs=0.01)
    assert all(c["largest_penetration_mm"] <= 0.05 for c in r["contact"].values())
    assert knee.fibrils and knee.membranes  # depth-dependent cartilage and meniscus networks


def test_knee_is_deterministic_and_follows_its_dimensions():
    a, b = reduced_knee(), reduced_knee()
    assert np.array_equal(a.mesh.points, b.mesh.points) and np.array_equal(a.mesh.hexes, b.mesh.hexes)
    wide = KneeSpec(REDUCED, KneeDimensions(condyle_width=28.0))
    mesh, _ = assemble(wide)
    z = mesh.points[np.unique(mesh.surfaces["femoral cartilage lateral articular"])][:, 2]
    assert np.ptp(z) == pytest.approx(28.0, abs=0.5)


def test_a_descending_trochlea_follows_its_smoothstep_and_hands_the_patella_to_the_condyles(simplified):
    """``trochlea_distal_drop`` (6 mm from 20 deg by default): the trochlea's ridges lie at its
    radius plus the cartilage less D (3x^2 - 2x^3) of the angle below ``trochlea_drop_from_deg``,
    D at its distal end, and less the end's roll R y^2 below ``trochlea_end_roll_from_deg``
    (3 mm from -12 deg); the knee then has patella-condyle and meniscus-trochlea pairs, and the
    patella and condyles, and the menisci and trochlea, leave the unpaired surfaces. A trochlea
    on a circular arc (no drop, no roll) has neither; a drop or roll that starts below the distal
    end is refused."""
    d = simplified.spec.dimensions
    assert (d.trochlea_distal_drop, d.trochlea_drop_from_deg) == (6.0, 20.0)
    assert (d.trochlea_end_roll_depth, d.trochlea_end_roll_from_deg) == (3.0, -12.0)
    art = np.unique(simplified.mesh.surfaces["trochlear cartilage articular"])
    x = simplified.mesh.points[art]
    ridge = np.isclose(np.abs(x[:, 2]), d.trochlea_half_width)
    theta = np.degrees(np.arctan2(x[ridge, 1], x[ridge, 0]))
    r = np.hypot(x[ridge, 0], x[ridge, 1])
    u = np.clip((20.0 - theta) / 40.0, 0.0, 1.0)
    y = np.clip((-12.0 - theta) / 8.0, 0.0, 1.0)
    expected = d.trochlea_radius + d.femoral_cartilage - 6.0 * u**2 * (3 - 2 * u) - 3.0 * y**2
    np.testing.assert_allclose(r, expected, atol=1e-9)
    assert theta.min() == pytest.approx(-20.0) and r[np.argmin(theta)] == pytest.approx(34.0 - 6.0 - 3.0)
    names = {c.name for c in simplified.contacts}
    assert {"pc_medial", "pc_lateral"} <= names
    assert all(c.slave == "patellar cartilage articular" for c in simplified.contacts if c.name.startswith("pc_"))
    tm = {c.name: (c.slave, c.master) for c in simplified.contacts if c.name.startswith("tm_")}
    assert tm == {f"tm_{s}": (f"meniscus {s} superior", "trochlear cartilage articular") for s in ("medial", "lateral")}
    assert "femoral cartilage medial" not in simplified.unpaired()
    assert simplified.unpaired()["trochlear cartilage"] == (
        "tibial cartilage medial articular",
        "tibial cartilage lateral articular",
    )
    circular = Knee.parametric("simplified", KneeDimensions(trochlea_distal_drop=0.0, trochlea_end_roll_depth=0.0))
    assert not any(c.name.startswith(("pc_", "tm_")) for c in circular.contacts)
    assert circular.unpaired()["femoral cartilage medial"] == ("patellar cartilage articular",)
    with pytest.raises(ValueError, match="trochlea_drop_from_deg .-30. must lie above trochlea_from_deg .-20."):
        Knee.parametric("simplified", KneeDimensions(trochlea_distal_drop=2.0, trochlea_drop_from_deg=-30.0))
    with pytest.raises(ValueError, match="trochlea_end_roll_from_deg .-25. must lie above trochlea_from_deg .-20."):
        Knee.parametric("simplified", KneeDimensions(trochlea_end_roll_from_deg=-25.0))


def test_the_descended_trochlea_lies_over_the_condyles_then_rolls_in_under_them(simplified):
    """Where the trochlea overlaps the condyles (ML) and they lie on the same ray from the
    flexion axis, the trochlea's articular surface is the outer one down to 2 deg below the
    start of its end's roll (-12 deg), past the condyles' anterior ends (-6.5 to -12.4 deg): a
    patella sliding down the trochlea meets no condyle edge. Its end then rolls into the bone,
    so that at its distal end (-20 deg) the facets (|Z| 14-20 mm) lie 1.2-1.7 mm under the
    condyles: the patella, borne by the condyles there, meets no ledge (without the roll they
    stood 1.3-1.7 mm over them, and the groove's floor ended in a square edge). The condyle's
    surface at a given Z is its sagittal profile offset by the frontal drop (closed form)."""
    from warpknee.geometry.knee.parts import condyle_profile

    d = simplified.spec.dimensions
    x = simplified.mesh.points[np.unique(simplified.mesh.surfaces["trochlear cartilage articular"])]
    inner = 0.5 * d.notch_width
    rf = d.condyle_frontal_radius + d.femoral_cartilage
    gaps, ends = [], []
    facets = x[np.abs(x[:, 2]) > inner]
    for z in np.unique(np.round(np.abs(facets[:, 2]), 6)):  # one condyle section per column
        s = z - (inner + 0.5 * d.condyle_width)  # from the condyle's mid-line
        curve, _ = condyle_profile(d, d.femoral_cartilage - (rf - np.sqrt(rf**2 - s**2)), 1500)
        front = curve[curve[:, 0] > 0.0]  # in front of the axis the polar angle rises along it
        ang = np.arctan2(front[:, 1], front[:, 0])
        p = facets[np.isclose(np.abs(facets[:, 2]), z)]
        a = np.arctan2(p[:, 1], p[:, 0])
        below = a <= ang.max()  # not above the condyle's anterior end
        gap = np.hypot(p[below, 0], p[below, 1]) - np.interp(a[below], ang, np.hypot(front[:, 0], front[:, 1]))
        gaps += gap[np.degrees(a[below]) >= d.trochlea_end_roll_from_deg - 2.0].tolist()
        if z >= 14.0:
            ends += gap[np.degrees(a[below]) < d.trochlea_from_deg + 0.1].tolist()
    assert len(gaps) >= 8 and len(ends) >= 4  # the columns in front of the condyles' ends
    assert min(gaps) > 0.0
    assert -2.0 < min(ends) and max(ends) < -1.0, ends
    square = Knee.parametric("simplified", KneeDimensions(trochlea_end_roll_depth=0.0))
    end = square.mesh.points[np.unique(square.mesh.surfaces["trochlear cartilage articular"])]
    end = end[np.degrees(np.arctan2(end[:, 1], end[:, 0])) < d.trochlea_from_deg + 0.1]
    assert np.hypot(end[:, 0], end[:, 1]).min() == pytest.approx(34.0 - 6.0 - 4.0, abs=0.01)  # the groove floor


def test_pressure_maps_draw_the_plateau_in_the_tibias_frame():
    """``in_tibia_frame`` takes the tibia's rigid motion back: after a rigid motion of the tibia
    (90 deg of flexion, 5 deg of internal rotation and a translation), set on its tied nodes by
    the rigid-body kinematics, those nodes come back to their reference positions, so a flexed
    plateau is drawn from above, not edge-on; the femur's nodes, which did not move, do not."""
    from warpknee.knee.options import KneeRunOptions
    from warpknee.knee.run import KneeRun
    from warpknee.report.frames import in_tibia_frame

    run = KneeRun.start(reduced_knee(), KneeRunOptions())
    rigid = run.layout.rigid
    names = [b.name for b in rigid.bodies]
    tibia, femur = names.index("tibia"), names.index("femur")
    u = np.zeros_like(run.solver.u)
    u[rigid.t_node(tibia)] = [3.0, -2.0, 1.5]
    u[rigid.r_node(tibia)] = np.radians([90.0, 5.0, -2.0])
    rigid.kinematics(u)
    run.solver.u = u
    n = run.knee.mesh.n_nodes  # (rows past the mesh's are the bodies' points)
    tied = rigid.slaves[(rigid.slave_body == tibia) & (rigid.slaves < n)]
    assert np.abs(u[tied]).max() > 10.0  # they did move
    np.testing.assert_allclose(in_tibia_frame(run, tied), run.knee.mesh.points[tied], atol=1e-9)
    still = rigid.slaves[(rigid.slave_body == femur) & (rigid.slaves < n)]
    assert np.abs(in_tibia_frame(run, still) - run.knee.mesh.points[still]).max() > 10.0


def test_patellar_contact_adds_the_trochlea_and_condyle_pairs_node_by_node():
    """The patellofemoral record sums, node by node on the patella, the forces of ``pf`` and
    the ``pc_`` pairs (pairs without the patella left out): force the resultant's length, area the nodes
    bearing load, peak the largest nodal pressure, mean force over area."""
    from types import SimpleNamespace

    from warpknee.knee.run import KneeRun

    patella = SimpleNamespace(name="patellar cartilage articular", node_area=np.array([1.0, 2.0, 4.0]))
    other = SimpleNamespace(name="femoral cartilage medial articular", node_area=np.ones(3))

    tibial = SimpleNamespace(name="tibial cartilage medial articular", node_area=np.ones(3))

    def pair(name, forces, first=patella):
        f, nodes = np.asarray(forces, dtype=float), np.arange(3)
        forces_on = {first.name: (nodes, f), other.name: (nodes, -f)}
        return SimpleNamespace(name=name, a=first, b=other, nodal_forces=lambda: forces_on)

    pairs = [
        pair("pf", [[0, 0, 3], [0, 0, 0], [0, 0, 0]]),
        pair("pc_medial", [[0, 0, 1], [0, 4, 0], [0, 0, 0]]),
        pair("tf_medial", [[9, 9, 9], [9, 9, 9], [9, 9, 9]], first=tibial),
    ]
    run = SimpleNamespace(layout=SimpleNamespace(problem=SimpleNamespace(contact=SimpleNamespace(pairs=pairs))))
    c = KneeRun.patellar_contact(run)
    assert c["force_N"] == pytest.approx(np.hypot(4.0, 4.0))
    assert c["area_mm2"] == pytest.approx(3.0)
    assert c["peak_MPa"] == pytest.approx(4.0)  # node 0: 4 N on 1 mm^2
    assert c["mean_MPa"] == pytest.approx(np.hypot(4.0, 4.0) / 3.0)
    only_pf = KneeRun.patellar_contact(
        SimpleNamespace(layout=SimpleNamespace(problem=SimpleNamespace(contact=SimpleNamespace(pairs=pairs[:1]))))
    )
    assert only_pf["force_N"] == pytest.approx(3.0) and only_pf["area_mm2"] == pytest.approx(1.0)


def test_knee_model_parts(simplified):
    k = simplified
    import warpknee as wk

    assert wk.Knee is Knee
    assert {b.name for b in k.bodies} == {"femur", "tibia", "patella"}
    assert {lig.name for lig in k.ligaments} >= {"ACL-am", "PCL-pm", "MCL-superficial", "LCL", "patellar-tendon"}
    assert {c.name for c in k.contacts} == {
        "tf_medial",
        "tf_lateral",
        "fm_medial",
        "fm_lateral",
        "mt_medial",
        "mt_lateral",
        "pf",
        "pc_medial",
        "pc_lateral",
        "tm_medial",
        "tm_lateral",
    }
    for side in ("medial", "lateral"):
        cov = k.mesh.node_sets[f"tibial plateau {side} covered"]
        unc = k.mesh.node_sets[f"tibial plateau {side} uncovered"]
        assert len(cov) > 0 and len(unc) > 0 and not np.intersect1d(cov, unc).size
    horns = np.concatenate([k.mesh.element_sets[f"{m} horns"] for m in MENISCI])
    assert len(horns) > 0


def test_reduced_compression_to_1000_N_obeys_the_statics_of_the_tibia(tmp_path):
    """0 to 1000 N axial on a reduced simplified knee (3 mm elements), in 250 N levels. (With
    the analytic contact tangent and full-height horns the tibia snapped into internal rotation
    near 700 N, a limit point the study traversed; with the overlaps' tangent and tapered horns
    load control goes straight through. The traverse is tested on its own below.) At
    every level the tibia is in equilibrium to 1e-6 of the load, the forces on it close, the
    stabilising springs carry next to nothing, the equilibrium is stable (positive
    free-rotation stiffness) and both compartments carry load."""
    from warpknee.studies.compression import run_compression

    knee = reduced_knee()
    s = run_compression(knee, tmp_path, max_force_N=1000.0, levels=4, progress=lambda *a: None, maps_at=(1000.0,))
    assert s["meta"]["completed"], s["meta"]["message"]
    assert [lv["axial_force_N"] for lv in s["levels"]] == [20.0, 250.0, 500.0, 750.0, 1000.0]
    for lv in s["levels"]:
        force = lv["axial_force_N"]
        assert lv["tibia_balance"]["residual_N"] < 1e-6 * max(force, 1000.0)
        c = lv["contact"]
        total = c["tf_medial"]["force_N"] + c["tf_lateral"]["force_N"]
        assert total > force  # the load plus the ligaments' pull
        assert c["tf_medial"]["force_N"] > 0.2 * total and c["tf_lateral"]["force_N"] > 0.2 * total
        assert 0.0 <= c["menisci_share"] < 1.0
        # each plateau's centre of pressure on its own side of the tibia (medial is -Z), on the plateau
        medial, lateral = c["tf_medial"]["cop_mm"], c["tf_lateral"]["cop_mm"]
        assert -35.0 < medial[2] < -8.0 and 8.0 < lateral[2] < 35.0
        assert all(-20.0 < p[0] < 20.0 and -30.0 < p[1] < -15.0 for p in (medial, lateral))
        st = lv["statics"]
        forces = st["contact_N"] + st["ligaments_N"] + st["applied_N"] + st["spines_N"] + st["other_N"]
        # exactly, once the Newton residual left on the tibia's cartilage and menisci is counted
        assert forces + st["residual_N"] == pytest.approx(0.0, abs=1e-9 * total)
        assert abs(st["residual_N"]) < 2e-4 * total  # and that residual is at the Newton tolerance
        for body in lv["stabilization"].values():  # settled: the springs hold no load of the joint
            assert np.linalg.norm(body["force_N"]) < 0.2 + 1e-9
            assert np.linalg.norm(body["moment_Nmm"]) < 20.0 + 1e-9
        assert lv["rotation_stiffness"]["smallest_Nm_per_deg"] > 0.0
    assert (tmp_path / "summary.json").exists() and (tmp_path / "levels.csv").exists()
    assert (tmp_path / "figures" / "plateau_pressure_1000N.png").exists()


@pytest.mark.slow  # over 15 s on 2 cores: run with -m slow
def test_the_knee_runs_with_any_hexahedron_blend():
    """``KneeRunOptions.mean_dilatation`` picks the knee's element: 0.9 of the volumetric
    potential on the mean dilatation by default, or pure mean dilatation (1) or full
    integration (0). Full integration locks a little at the cartilage's and menisci's
    nu = 0.45, so after the prestrain step the tibia has moved up by less (0.61 against
    0.64 mm on this reduced knee), but by less than 10 % less; the default lies between."""
    from warpknee.knee.options import KneeRunOptions
    from warpknee.knee.run import KneeRun

    assert KneeRunOptions().mean_dilatation == 0.9
    knee = reduced_knee()
    lift = []
    for share in (1.0, 0.9, 0.0):
        run = KneeRun.start(knee, KneeRunOptions(mean_dilatation=share))
        assert run.layout.problem.solid.mean_dilatation == share
        run.solve("prestrain", run.loads(axial_N=20.0), 4)
        lift.append(run.solver.u[run.layout.translation_node("tibia"), 1])
    assert 0.9 * lift[0] < lift[2] < lift[1] < lift[0]


@pytest.mark.slow  # over half a minute on 2 cores: run with -m slow
def test_the_traverse_reaches_the_equilibrium_load_control_reaches():
    """``KneeRun.traverse`` (re-anchored springs over pseudo-time, for levels load control cannot
    reach) ends where load control and the springs' release end: the reduced knee at 300 N
    axial, the tibia's translation within 0.05 mm and its rotations within 0.2 degrees; the
    springs end released. Every traverse solve is stabilised and keeps the contact multipliers
    as they are (no augmented-Lagrangian round), except a last one at the state reached, which
    closes the gaps where they exceed the tolerance."""
    from warpknee.knee.options import KneeRunOptions
    from warpknee.knee.run import KneeRun

    knee = reduced_knee()
    ends = []
    for traverse in (False, True):
        run = KneeRun.start(knee, KneeRunOptions())
        run.solve("prestrain", run.loads(axial_N=20.0), 4)
        target = run.loads(axial_N=300.0)
        if traverse:
            first = len(run.log)
            assert run.traverse("300 N", target, 2) >= 1
            passes = [e for e in run.log[first:] if e.get("stabilised")]
            closing = [e for e in run.log[first:] if not e.get("stabilised")]
            assert passes and all(e["augmentations"] == 0 for e in passes)
            assert len(closing) <= 1 and all(e["gaps_closed"] and e is run.log[-1] for e in closing)
            assert run.solver.options.augment
        else:
            run.reach_released("300 N", target, 2)
        assert run.springs_released()
        lay = run.layout
        u = run.solver.u
        ends.append((u[lay.translation_node("tibia")].copy(), np.degrees(u[lay.rotation_node("tibia")])))
    (t0, r0), (t1, r1) = ends
    assert np.abs(t1 - t0).max() < 0.05 and np.abs(r1 - r0).max() < 0.2, ends


def test_close_gaps_augments_a_state_solved_with_its_multipliers_held():
    """A level solved without augmented-Lagrangian rounds (``NewtonOptions.augment`` off, as a
    traverse's passes are) penetrates beyond the gap tolerance; ``close_gaps`` solves it again
    with the rounds on, which brings the penetration within it, and a state within it is left
    alone (no solve)."""
    from warpknee.knee.options import KneeRunOptions
    from warpknee.knee.run import KneeRun

    run = KneeRun.start(reduced_knee(), KneeRunOptions())
    run.solve("prestrain", run.loads(axial_N=20.0), 4)
    target = run.loads(axial_N=300.0)
    run.solver.options.augment = False
    run.solve("300 N, multipliers held", target, 2)
    run.solver.options.augment = True
    prob = run.layout.problem
    assert run.log[-1]["augmentations"] == 0 and prob.penetrating()
    held = prob.contact.penetration()
    assert run.close_gaps("300 N", target) == 1
    assert run.log[-1]["gaps_closed"] and run.log[-1]["augmentations"] >= 1
    assert not prob.penetrating() and prob.contact.penetration() < held
    assert run.close_gaps("300 N", target) == 0


def test_reduced_passive_flexion_obeys_the_statics_of_the_tibia(tmp_path):
    """Passive flexion of the reduced knee to 10 degrees: the prescribed angle is reached, the
    tibia is in equilibrium (residual, and the forces on it summing to zero), the stabilising
    spring carries next to nothing, both compartments stay loaded, and the tables and figures
    are written."""
    from warpknee.report import render
    from warpknee.studies.flexion import run_flexion

    knee = reduced_knee()
    s = run_flexion(
        knee,
        tmp_path,
        max_angle_deg=10.0,
        step_deg=10.0,
        progress=lambda *a: None,
        rotation_step_deg=2.0,
        maps_at=(10.0,),
    )
    assert s["meta"]["completed"], s["meta"]["message"]
    assert [lv["flexion_deg"] for lv in s["levels"]] == [0.0, 10.0]
    last = s["levels"][-1]
    assert last["tibia"]["rotation_deg"]["flexion"] == pytest.approx(10.0, abs=1e-9)
    assert last["tibia_balance"]["residual_N"] < 1e-3
    c = last["contact"]
    total = c["tf_medial"]["force_N"] + c["tf_lateral"]["force_N"]
    assert c["tf_medial"]["force_N"] > 0.2 * total and c["tf_lateral"]["force_N"] > 0.2 * total
    st = last["statics"]
    forces = st["contact_N"] + st["ligaments_N"] + st["applied_N"] + st["spines_N"] + st["other_N"]
    assert forces + st["residual_N"] == pytest.approx(0.0, abs=1e-9 * total)
    assert abs(st["residual_N"]) < 1e-3 * total
    assert abs(st["other_N"]) < 0.02 * total
    assert np.isfinite(last["flexion_moment_Nm"])
    # the patella flexes with the knee and rides down its trochlea (it was built at 30 deg on it)
    pat, first = last["patella"], s["levels"][0]["patella"]
    assert pat["rotation_deg"]["flexion"] > first["rotation_deg"]["flexion"]
    assert pat["trochlear_angle_deg"] < first["trochlear_angle_deg"] - 3.0
    assert abs(first["trochlear_angle_deg"] - 30.0) < 5.0
    assert last["unpaired_clearance"]["smallest_mm"] > 0.0
    # re-anchored at each level, the stabilising springs carry next to nothing of the joint's load
    for body in last["stabilization"].values():
        assert np.linalg.norm(body["force_N"]) < 0.02 * total
    assert (tmp_path / "levels.csv").read_text().count("\n") == 3
    assert (tmp_path / "figures" / "plateau_pressure_10deg.png").exists()
    assert (tmp_path / "figures" / "flexion.png").exists()
    if render.available():  # pyvista is in the test extra
        assert (tmp_path / "figures" / "plateau_pressure_10deg_3d.png").stat().st_size > 10_000
    with pytest.raises(ValueError, match="step_deg"):
        run_flexion(knee, tmp_path / "bad", max_angle_deg=90.0, step_deg=0.0)


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason="the meniscotibial ligaments hold the menisci where they sit at full extension, and in "
    "deep flexion the femur wedges them against the tibia: on the reduced knee at 90 deg the PCL "
    "carries 382 N and the femur presses 446 N on the menisci (164 and 175 N without the "
    "ligaments, 327 and 362 N at a quarter of their stiffness); the simplified knee's femoral "
    "cartilage inverts short of 90 deg (docs/knee.md, passive flexion study)",
)
def test_the_simplified_knee_flexes_to_90_degrees(tmp_path):
    """The simplified knee, whose trochlea descends onto the condyles (docs/knee.md): every
    level of passive flexion converges to 90 degrees, the patella's centre passes the
    trochlea's distal end and the condyles take over part of its load, the tibia stays in
    equilibrium and no unpaired surfaces meet. About 9 minutes on two cores."""
    from warpknee.studies.flexion import run_flexion

    knee = Knee.parametric("simplified")
    s = run_flexion(knee, tmp_path, max_angle_deg=90.0, step_deg=15.0, progress=lambda *a: None, maps_at=())
    assert s["meta"]["completed"], s["meta"]["message"]
    assert [lv["flexion_deg"] for lv in s["levels"]] == [0.0, 15.0, 30.0, 45.0, 60.0, 75.0, 90.0]
    last = s["levels"][-1]
    assert last["patella"]["trochlear_angle_deg"] < knee.spec.dimensions.trochlea_from_deg
    pairs = last["contact"]["pairs"]
    assert pairs["pc_medial"]["force_N"] + pairs["pc_lateral"]["force_N"] > 0.2 * last["contact"]["pf"]["force_N"]
    assert last["contact"]["pf"]["force_N"] >= pairs["pf"]["force_N"]
    total = last["contact"]["tf_medial"]["force_N"] + last["contact"]["tf_lateral"]["force_N"]
    assert abs(last["statics"]["residual_N"]) < 1e-3 * total
    assert min(lv["unpaired_clearance"]["smallest_mm"] for lv in s["levels"]) > 0.0


def test_patella_pose_matches_a_rigid_fit_of_its_nodes():
    """The patella's reported pose against a least-squares rigid fit (Kabsch) of the positions
    of its tied nodes, for a pose set through its Cardan angles: the fitted rotation is a
    flexion about the femur's -Z of the reported angle, spin and tilt agree, and the reported
    trochlear angle is the polar angle of its moved reference point."""
    from warpknee.knee.options import KneeRunOptions
    from warpknee.knee.run import KneeRun

    run = KneeRun.start(reduced_knee(), KneeRunOptions())
    lay, u = run.layout, run.solver.u
    rigid = lay.rigid
    b = lay.body_index("patella")
    u[lay.rotation_node("patella")] = np.radians([-40.0, 3.0, -5.0])  # Cardan Z-X-Y
    u[lay.translation_node("patella")] = [-12.0, -25.0, 1.5]
    rigid.kinematics(u)
    nodes = rigid.bodies[b].nodes
    x0 = rigid.x_ref[nodes]
    x1 = x0 + u[nodes]
    c0, c1 = x0.mean(axis=0), x1.mean(axis=0)
    w, _, vt = np.linalg.svd((x1 - c1).T @ (x0 - c0))
    d = np.sign(np.linalg.det(w @ vt))
    rot = w @ np.diag([1.0, 1.0, d]) @ vt
    pose = run.patella()
    # Rz(rz) Rx(rx) Ry(ry): rz from the fitted rotation's first two rows of its Y column
    rz = np.degrees(np.arctan2(-rot[0, 1], rot[1, 1]))
    rx = np.degrees(np.arcsin(rot[2, 1]))
    ry = np.degrees(np.arctan2(-rot[2, 0], rot[2, 2]))
    assert pose["rotation_deg"]["flexion"] == pytest.approx(-rz, abs=1e-9) and -rz == pytest.approx(40.0)
    assert pose["rotation_deg"]["spin"] == pytest.approx(rx, abs=1e-9)
    assert pose["rotation_deg"]["tilt"] == pytest.approx(ry, abs=1e-9)
    centre = c1 + rot @ (rigid.centres[b] - c0)
    assert pose["translation_mm"] == pytest.approx(centre - rigid.centres[b], abs=1e-9)
    assert pose["trochlear_angle_deg"] == pytest.approx(np.degrees(np.arctan2(centre[1], centre[0])), abs=1e-9)


def test_rotation_stiffness_matches_a_re_solve():
    """The tibia's free-rotation compliance from the linearised knee predicts the rotations a
    small extra JCS moment produces when the knee is solved again (reduced knee, 100 N axial)."""
    from warpknee.knee.options import KneeRunOptions
    from warpknee.knee.run import KneeRun

    run = KneeRun.start(reduced_knee(), KneeRunOptions())
    run.solve("load", run.loads(axial_N=100.0), increments=4)
    rs = run.rotation_stiffness()
    assert rs["angles"] == ["adduction", "internal"]
    c = np.array(rs["compliance_deg_per_Nm"])
    assert np.all(np.diag(c) > 0) and rs["smallest_Nm_per_deg"] > 0  # stable at 100 N
    lay, solver = run.layout, run.solver
    r = lay.rotation_node("tibia")
    jcs = lay.rigid.bodies[lay.body_index("tibia")].rotation_axes
    before = np.degrees(solver.u[r].copy())
    target = run.loads(axial_N=100.0)
    moment_Nm = 0.02
    target.force[r] += 1e3 * moment_Nm * jcs.dual_basis(jcs.rotation(solver.u[r], degrees=False))[:, 2]
    run.solve("extra internal moment", target)
    change = np.degrees(solver.u[r]) - before
    assert change[1:] == pytest.approx(c[:, 1] * moment_Nm, rel=0.1, abs=0.02 * abs(c[1, 1] * moment_Nm))


def test_springs_without_stiffness_stay_finite_when_stiffened_and_restored():
    """With all three tibial angles prescribed (the stance driver), the tibia's rotation spring
    has no stiffness. Stiffening the springs for a traverse and giving them back their nominal
    stiffness must leave every anchor finite and that spring carrying nothing, while a spring
    that does act keeps its load."""
    from warpknee.knee.options import KneeRunOptions
    from warpknee.knee.run import KneeRun

    run = KneeRun.start(reduced_knee(), KneeRunOptions(), held_rotations=(0, 1, 2))
    prob = run.layout.problem
    nominal = prob.spring_stiffness()
    assert np.any(nominal == 0) and np.any(nominal > 0)
    u = run.solver.u.copy()
    t = run.layout.translation_node("tibia")
    u[t] += np.array([0.3, -0.2, 0.1])  # stretch the tibia's translation spring
    loads = prob.spring_loads(u)
    prob.set_springs(np.where(nominal > 0, 25.0 * nominal, 0.0), u)
    prob.set_springs(nominal, u)
    state = prob.spring_state()
    assert np.all(np.isfinite(state[1]))
    after = prob.spring_loads(u)
    for body, (force, moment) in loads.items():
        assert after[body][0] == pytest.approx(force, abs=1e-12)
        assert after[body][1] == pytest.approx(moment, abs=1e-12)
    assert np.all(np.isfinite(prob.evaluate(u, run.solver.loads, want_tangent=False).residual))


def test_a_restored_snapshot_evaluates_with_its_own_springs():
    """``KneeRun.restore`` puts back the springs before it evaluates the state: a snapshot taken
    after the springs were re-anchored and softened (a settle pass) and restored into a run whose
    springs are nominal gives the residual of the run it was taken from, bit for bit."""
    from warpknee.knee.options import KneeRunOptions
    from warpknee.knee.run import KneeRun

    knee = reduced_knee()
    run = KneeRun.start(knee, KneeRunOptions())
    run.solve("load", run.loads(axial_N=100.0), increments=2)
    prob = run.layout.problem
    u = run.solver.u.copy()
    t = run.layout.translation_node("tibia")
    u[t] += np.array([0.2, -0.1, 0.05])  # the springs then carry load at the state
    prob.anchor_springs(run.solver.u)
    prob.scale_springs(0.1)
    run.set_state({**run.state(), "u": u})
    arrays = run.snapshot()
    other = KneeRun.start(knee, KneeRunOptions())
    assert not np.array_equal(other.layout.problem.spring_state()[1], arrays["spring_anchor"])
    other.restore(arrays)
    assert np.array_equal(other.solver.last.residual, run.solver.last.residual)
    assert np.any(other.solver.last.residual[t] != 0.0)


def test_committed_meshes_match_the_generator(simplified):
    """meshes/simplified.vtu is what ``Knee.parametric("simplified")`` builds (regenerate with
    ``warpknee mesh generate all --out meshes`` after changing the geometry)."""
    import json

    import meshio

    root = ROOT / "meshes"
    m = meshio.read(root / "simplified.vtu")
    assert np.allclose(m.points, simplified.mesh.points, atol=1e-9)
    assert np.array_equal(m.cells_dict["hexahedron"], simplified.mesh.hexes)
    meta = json.loads((root / "simplified.json").read_text())
    assert meta["dimensions"] == simplified.spec.dimensions.to_dict()
    assert meta["elements"] == simplified.mesh.n_elements


def test_an_interrupted_passive_study_resumes_to_the_same_levels(reduced_compression, tmp_path):
    """A compression study interrupted after its prestrain level goes on from the checkpoint
    with ``resume`` (the prestrain is not solved again) and ends with the uninterrupted run's
    levels; the checkpoint is gone once the study ends, and one of another study, or of another
    knee with the same dofs, is refused."""
    from warpknee.studies.compression import run_compression
    from warpknee.studies.levels import CHECKPOINT

    knee = reduced_knee()
    quiet = lambda *a: None  # noqa: E731
    _, ref = reduced_compression  # the same study, uninterrupted

    class Interrupted(Exception):
        pass

    def interrupt(line: str) -> None:
        if line.lstrip().startswith("20 N"):
            raise Interrupted

    out = tmp_path / "cut"
    with pytest.raises(Interrupted):
        run_compression(knee, out, max_force_N=250.0, levels=1, progress=interrupt, maps_at=())
    assert (out / CHECKPOINT).exists()
    with pytest.raises(
        ValueError,
        match=r"a checkpoint of another study \(levels: .*; meta.max_force_N: 250.0 in "
        r"the checkpoint, 500.0 now\)",
    ):
        run_compression(knee, out, max_force_N=500.0, levels=1, progress=quiet, maps_at=(), resume=True)
    # another knee with the same mesh and dofs (flatter plateaus): refused by its fingerprint
    flatter = reduced_knee(medial_slope_deg=7.0)
    assert flatter.mesh.n_nodes == knee.mesh.n_nodes and flatter.fingerprint() != knee.fingerprint()
    with pytest.raises(ValueError, match="a checkpoint of another study .meta.knee_fingerprint: '"):
        run_compression(flatter, out, max_force_N=250.0, levels=1, progress=quiet, maps_at=(), resume=True)
    lines: list[str] = []
    again = run_compression(
        knee, out, max_force_N=250.0, levels=1, progress=lines.append, maps_at=(), resume=True, verbose=True
    )
    assert any("going on from" in ln and "after 1 of 2 levels" in ln for ln in lines)
    assert any("solve" in ln and "Newton" in ln for ln in lines), lines  # verbose: a line per FE solve
    assert not (out / CHECKPOINT).exists()
    assert again["meta"]["completed"]

    def without_times(levels):
        return [{k: v for k, v in lv.items() if k != "seconds"} for lv in levels]

    assert without_times(again["levels"]) == without_times(ref["levels"])


def test_a_passive_study_resumed_from_a_damaged_checkpoint_starts_afresh(tmp_path):
    """``resume`` with a checkpoint cut short (a full disk, a killed copy): it is set aside as
    ``.unreadable``, the study says so, naming it, and starts afresh (stopped here at that line,
    before any solve)."""
    from warpknee.studies.compression import run_compression
    from warpknee.studies.levels import CHECKPOINT

    class Seen(Exception):
        pass

    out = tmp_path / "damaged"
    out.mkdir()
    (out / CHECKPOINT).write_bytes(b"PK\x03\x04 cut short")
    lines: list[str] = []

    def watch(line: str) -> None:
        lines.append(line)
        if "starting afresh" in line:
            raise Seen

    with pytest.raises(Seen):
        run_compression(reduced_knee(), out, max_force_N=250.0, levels=1, progress=watch, maps_at=(), resume=True)
    assert f"{out / CHECKPOINT}: not a readable checkpoint" in lines[-1]
    assert not (out / CHECKPOINT).exists() and (out / (CHECKPOINT + ".unreadable")).exists()


def test_a_study_stopped_at_a_level_keeps_its_checkpoint_and_resumes_there(reduced_compression, tmp_path, monkeypatch):
    """A level that does not converge stops the study (``meta.completed`` false, the message
    says why) and keeps the checkpoint of the levels before it, so that ``resume`` solves that
    level again from there, here to the uninterrupted run's levels."""
    from warpknee.fe.newton import ConvergenceError
    from warpknee.knee.run import KneeRun
    from warpknee.studies.compression import run_compression
    from warpknee.studies.levels import CHECKPOINT

    _, ref = reduced_compression  # the same study, uninterrupted
    real = KneeRun.reach_tightened

    def fail_at_250(self, name, *args, **kw):
        if name.startswith("250"):
            raise ConvergenceError("no convergence in the test's 250 N level")
        return real(self, name, *args, **kw)

    monkeypatch.setattr(KneeRun, "reach_tightened", fail_at_250)
    out, lines = tmp_path / "stopped", []
    stopped = run_compression(reduced_knee(), out, max_force_N=250.0, levels=1, progress=lines.append, maps_at=())
    assert not stopped["meta"]["completed"] and "the test's 250 N level" in stopped["meta"]["message"]
    assert len(stopped["levels"]) == 1 and (out / CHECKPOINT).exists()
    assert any(f"{out / CHECKPOINT} kept" in ln for ln in lines), lines
    monkeypatch.setattr(KneeRun, "reach_tightened", real)
    lines = []
    again = run_compression(
        reduced_knee(), out, max_force_N=250.0, levels=1, progress=lines.append, maps_at=(), resume=True
    )
    assert any("going on from" in ln and "after 1 of 2 levels" in ln for ln in lines), lines
    assert again["meta"]["completed"] and not (out / CHECKPOINT).exists()

    def without_times(levels):
        return [{k: v for k, v in lv.items() if k != "seconds"} for lv in levels]

    assert without_times(again["levels"]) == without_times(ref["levels"])


def test_signed_distance_to_a_box_matches_the_closed_form():
    """Signed distances to the boundary of a hexahedral box (2 x 1 x 1 mm): inside, the
    distance to the nearest face, negative; outside, the Euclidean distance to the box."""
    from warpknee.geometry.generators import box_mesh
    from warpknee.geometry.raycast import signed_distances

    mesh = box_mesh((2.0, 1.0, 1.0), (4, 2, 2))
    faces, _ = mesh.boundary_faces()
    q = np.array(
        [[0.5, 0.5, 0.5], [1.0, 0.3, 0.6], [1.9, 0.5, 0.5], [3.0, 0.5, 0.5], [3.0, 2.0, 2.0], [1.0, -0.25, 0.5]]
    )
    lo, hi = np.zeros(3), np.array([2.0, 1.0, 1.0])
    outside = np.linalg.norm(np.maximum(np.maximum(lo - q, q - hi), 0.0), axis=1)
    inside = np.minimum(q - lo, hi - q).min(axis=1)
    exact = np.where(outside > 0, outside, -inside)
    assert signed_distances(mesh.points, faces, q) == pytest.approx(exact, abs=1e-5)


def test_stability_note_names_where_the_stiffness_fell():
    """The sentence a stopped study adds: from the stiffest level to the last one, a warning
    when the stiffness fell below a quarter, and no false 'went from' when the last is stiffest."""
    from warpknee.studies.records import stability_note

    def levels(ks):
        return [{"x": 10.0 * i, "rotation_stiffness": {"smallest_Nm_per_deg": k}} for i, k in enumerate(ks)]

    falling = stability_note(levels([0.2, 0.3, 0.05]), "x", "deg")
    assert "went from 0.3 N m/deg at 10 deg to 0.05 at 20 deg" in falling and "limit point" in falling
    rising = stability_note(levels([0.1, 0.158]), "x", "deg")
    assert "highest at the last level reached (0.158 N m/deg at 10 deg)" in rising and "went from" not in rising
    assert stability_note(levels([0.1]), "x", "deg") == ""


def test_cli_dimension_overrides_build_that_knee_and_reject_bad_ones(capsys):
    """``--dimension NAME=VALUE`` builds the knee with that dimension changed, records what
    differs from the default, and a bad name or value is refused naming it."""
    from warpknee.cli import main
    from warpknee.cli.common import knee_with_changes as _knee

    knee = _knee("simplified", [("trochlea_from_deg", -40.0), ("clearance", 0.1)])
    assert knee.changed_dimensions() == {"trochlea_from_deg": -40.0, "clearance": 0.1}
    assert Knee.parametric("simplified").changed_dimensions() == {}

    def trochlea_angles(k):
        nodes = np.unique(k.mesh.hexes[k.mesh.element_sets["trochlear cartilage"]])
        x, y = k.mesh.points[nodes, 0], k.mesh.points[nodes, 1]
        return np.degrees(np.arctan2(y, x))

    assert trochlea_angles(knee).min() == pytest.approx(-40.0, abs=0.5)
    assert trochlea_angles(Knee.parametric("simplified")).min() == pytest.approx(-20.0, abs=0.5)
    # a stance study records them, so that --resume keeps only instants of the same knee
    from warpknee.gait.cohort import load_cohort
    from warpknee.instant.options import DriverOptions
    from warpknee.studies.stance import _meta

    assert _meta(knee, load_cohort("normal"), DriverOptions())["dimensions"] == knee.changed_dimensions()
    assert "dimensions" not in _meta(Knee.parametric("simplified"), load_cohort("normal"), DriverOptions())
    # ... and its fingerprint, which is what resuming compares: every dimension, so a knee whose
    # dimensions were given at what are now their defaults is the built-in knee
    default = Knee.parametric("simplified")
    assert default.fingerprint() == Knee.parametric("simplified").fingerprint()
    assert _knee("simplified", [("trochlea_distal_drop", 6.0)]).fingerprint() == default.fingerprint()
    assert len({knee.fingerprint(), default.fingerprint(), Knee.parametric("refined").fingerprint()}) == 3
    assert _meta(knee, load_cohort("normal"), DriverOptions())["knee_fingerprint"] == knee.fingerprint()
    bad = (
        ("trochlea_to=10", "unknown knee dimension 'trochlea_to'"),
        ("clearance=thin", "expected a number, got 'thin'"),
        ("clearance", "expected NAME=VALUE"),
    )
    for arg, words in bad:
        with pytest.raises(SystemExit):
            main(["mesh", "inspect", "simplified", "--dimension", arg])
        assert words in capsys.readouterr().err


def test_inspect_state_reports_a_part_pushed_into_another(tmp_path, capsys, simplified):
    """``mesh inspect --state``: with no displacement the clearance is the reference one; with
    the medial tibial cartilage moved so that its node nearest the trochlea lands on a node in
    the trochlea's middle layer, that surface is reported inside it; a file without the field
    or for another knee is refused, naming the file and the field."""
    import json

    import meshio

    from warpknee.cli import main

    m = simplified.mesh
    u = np.zeros_like(m.points)
    vtu = tmp_path / "zero.vtu"
    meshio.write(vtu, meshio.Mesh(m.points, [("hexahedron", m.hexes)], point_data={"displacement": u}))
    assert main(["mesh", "inspect", "simplified", "--json", "--state", str(vtu)]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["state"]["unpaired_clearance"] == r["unpaired_clearance"]
    key = "tibial cartilage medial articular / trochlear cartilage"
    tib = np.unique(m.surfaces["tibial cartilage medial articular"])
    tro = np.unique(m.hexes[m.element_sets["trochlear cartilage"]])
    mid = tro[np.abs(np.linalg.norm(m.points[tro, :2], axis=1) - 33.0) < 0.6]  # middle layer, groove sides
    mid = mid[np.abs(np.degrees(np.arctan2(m.points[mid, 1], m.points[mid, 0])) - 20.0) < 10.0]
    p = tib[np.argmin(np.linalg.norm(m.points[tib] - m.points[mid].mean(axis=0), axis=1))]
    q = mid[np.argmin(np.linalg.norm(m.points[mid] - m.points[p], axis=1))]
    u[np.unique(m.hexes[m.element_sets["tibial cartilage medial"]])] = m.points[q] - m.points[p]
    pushed = tmp_path / "pushed.vtu"
    meshio.write(pushed, meshio.Mesh(m.points, [("hexahedron", m.hexes)], point_data={"displacement": u}))
    assert main(["mesh", "inspect", "simplified", "--json", "--state", str(pushed)]) == 0
    r = json.loads(capsys.readouterr().out)
    pushed_in = (r["state"]["unpaired_clearance"]["surfaces_mm"][key], r["state"]["unpaired_clearance"]["smallest_mm"])
    assert max(pushed_in) < -0.2  # reported inside it (-0.27 mm on the current knee, +7.7 at the reference pose)
    bare = tmp_path / "bare.vtu"
    meshio.write(bare, meshio.Mesh(m.points, [("hexahedron", m.hexes)]))
    with pytest.raises(SystemExit, match="no point field 'displacement'"):
        main(["mesh", "inspect", "simplified", "--state", str(bare)])
    from warpknee.geometry.generators import box_mesh

    box = box_mesh((1.0, 1.0, 1.0), (2, 2, 2))
    other = tmp_path / "other.vtu"
    meshio.write(
        other,
        meshio.Mesh(box.points, [("hexahedron", box.hexes)], point_data={"displacement": np.zeros_like(box.points)}),
    )
    with pytest.raises(SystemExit, match=rf"shape \(27, 3\), the simplified knee has {m.n_nodes} nodes"):
        main(["mesh", "inspect", "simplified", "--state", str(other)])
    # by more than 0.3 mm: -0.27 mm on the current knee, recorded as an expected failure
    if max(pushed_in) >= -0.3:
        pytest.xfail(f"pushed part reported {max(pushed_in):.2f} mm inside, not beyond -0.3 mm")


def test_trochlea_note_names_a_patella_running_off_its_trochlea():
    from warpknee.studies.flexion import trochlea_note

    def level(x, angle):
        return {"flexion_deg": x, "patella": {"trochlear_angle_deg": angle}}

    note = trochlea_note([level(45.0, -9.4), level(60.0, -21.8)], -20.0)
    assert "at 60 deg the patella's centre was at -21.8 deg" in note and "distal end is at -20 deg" in note
    assert trochlea_note([level(45.0, -9.4)], -40.0) == ""  # well on its trochlea
    assert trochlea_note([{"flexion_deg": 0.0}], -20.0) == ""  # levels without the pose


def test_tibial_spines_sit_in_the_notch_under_the_condyles(simplified):
    """The spines (rigid stops on the tibia) start their clearance from the notch walls, rise
    above the plateaus' inner edges, and stay inside the condyles' bone profile from 0 to
    110 degrees of flexion, where the walls bound them; radius 0 removes them."""
    from warpknee.geometry.knee.parts import condyle_profile

    d = simplified.spec.dimensions
    spines = {s.name: s for s in simplified.stops}
    assert set(spines) == {"tibial spine medial", "tibial spine lateral"}
    mesh = simplified.mesh
    for side, s in (("medial", -1.0), ("lateral", 1.0)):
        stop = spines[f"tibial spine {side}"]
        c = np.array(stop.centre.position)
        assert stop.centre.body == "tibia" and np.sign(c[2]) == s
        assert stop.gap_mm(c) == pytest.approx(d.tibial_spine_clearance, abs=1e-12)
        # the wall pushes the spine towards the notch's middle
        assert np.dot(stop.normal, [0.0, 0.0, -s]) == pytest.approx(1.0)
        plateau = mesh.points[np.unique(mesh.surfaces[f"tibial cartilage {side} articular"])]
        inner = plateau[(np.abs(plateau[:, 2]) < 0.5 * d.plateau_gap + 3.0) & (np.abs(plateau[:, 0]) < 5.0)]
        assert c[1] + stop.radius_mm > inner[:, 1].max() + 3.0  # a spine, not a dent
    bone, _ = condyle_profile(d, 0.0, 400)
    polar = np.arctan2(bone[:, 0], -bone[:, 1])  # from -Y (distal) towards +X (anterior)
    radius = np.linalg.norm(bone, axis=1)
    for flexion in np.radians(np.arange(0.0, 111.0, 5.0)):
        # the tibia flexes about the axis: the centres go back round it at their depth
        assert np.interp(-flexion, polar, radius) > d.tibial_spine_depth + 1.0
    assert Knee.parametric("simplified", KneeDimensions(tibial_spine_radius=0.0)).stops == []
    with pytest.raises(ValueError, match="notch"):
        from warpknee.knee.model import tibial_spines

        tibial_spines(KneeDimensions(tibial_spine_radius=6.0, tibial_spine_clearance=4.0))


@pytest.mark.slow  # over half a minute on 2 cores: run with -m slow
def test_tibial_spines_hold_the_tibia_across_the_knee():
    """The reduced knee at 500 N axial, rotations held, then 150 N of medial shear on the tibia:
    with the spines it moves no further than their clearance plus the stop law's penetration
    under the whole shear (the medial spine takes a large part of it, its push the law's at its
    gap; the congruent menisci, held by their meniscotibial ligaments, take most of the rest);
    without them only the ligaments' tilt and the menisci hold it, twice as far."""
    from warpknee.knee.model import TIBIAL_SPINE_STIFFNESS_N_PER_MM as K
    from warpknee.knee.model import TIBIAL_SPINE_TRANSITION_MM as D_T
    from warpknee.knee.options import KneeRunOptions
    from warpknee.knee.run import KneeRun

    shear = 150.0
    moved = {}
    for radius in (2.5, 0.0):
        knee = reduced_knee(tibial_spine_radius=radius)
        spec = knee.spec
        run = KneeRun.start(knee, KneeRunOptions(), held_rotations=(0, 1, 2))
        run.reach_released("prestrain", run.loads(axial_N=20.0), increments=4)
        target = run.loads(axial_N=500.0)
        run.reach_released("500 N", target, increments=2)
        target.force[run.layout.translation_node("tibia"), 2] -= shear
        run.reach_released("shear", target, increments=2)
        assert run.springs_released()
        moved[radius] = run.tibia()["translation_mm"][2]
        if radius > 0.0:
            spines = run.tibial_spines()
            medial, lateral = spines["tibial spine medial"], spines["tibial spine lateral"]
            d = -medial["gap_mm"]
            assert d > D_T and medial["force_N"] == pytest.approx(K * (d - D_T / 2), rel=1e-9)
            assert 0.3 * shear < medial["force_N"] < shear and lateral["force_N"] == 0.0
            bound = spec.dimensions.tibial_spine_clearance + shear / K + D_T / 2
            assert -bound < moved[radius] < 0.0
    # without them the tibia slides 3.9 mm, more than twice as far as with them (1.7 mm)
    assert moved[0.0] < moved[2.5] - 1.5


def _reduced_finer() -> Knee:
    """The reduced knee's geometry meshed finer (2.4 against 3 mm in-plane)."""
    from dataclasses import replace

    spec = KneeSpec(replace(REDUCED, name="reduced-fine", element_size=2.4))
    mesh, info = assemble(spec)
    return Knee._from_parts("reduced-fine", mesh, info, spec)


@pytest.fixture(scope="module")
def reduced_compression(tmp_path_factory):
    """The reduced knee's compression to 250 N (the prestrain and one level), its folder and
    summary: every level keeps its state there."""
    from warpknee.studies.compression import run_compression

    out = tmp_path_factory.mktemp("compression")
    summary = run_compression(reduced_knee(), out, max_force_N=250.0, levels=1, progress=lambda *a: None, maps_at=())
    return out, summary


def test_the_mirrored_knee_under_the_mirrored_load_carries_the_same_forces(reduced_compression, tmp_path):
    """The left knee (the right one reflected through z -> -z, Knee.mirrored) compressed as the
    right one is: every force, area and pressure the same and the motion reflected, to the
    solver's tolerance (an area to one node's share where a node touches or not at the preload)."""
    from warpknee.studies.compression import run_compression

    _, right = reduced_compression
    knee = reduced_knee().mirrored()
    assert knee.side == "left" and knee.fingerprint() != reduced_knee().fingerprint()
    left = run_compression(knee, tmp_path, max_force_N=250.0, levels=1, progress=lambda *a: None, maps_at=())
    assert left["meta"]["completed"], left["meta"]["message"]
    for r, lv in zip(right["levels"], left["levels"], strict=True):
        load = r["axial_force_N"]
        for pair in ("tf_medial", "tf_lateral", "pf"):
            a, b = r["contact"][pair], lv["contact"][pair]
            for key in ("force_N", "covered_N", "uncovered_N"):
                assert b[key] == pytest.approx(a[key], rel=1e-3, abs=1e-3 * load), (load, pair, key)
            assert b["peak_MPa"] == pytest.approx(a["peak_MPa"], rel=5e-3), (load, pair)
            assert b["area_mm2"] == pytest.approx(a["area_mm2"], rel=0.02), (load, pair)
        for pair in ("tf_medial", "tf_lateral"):
            cop_r, cop_l = np.array(r["contact"][pair]["cop_mm"]), np.array(lv["contact"][pair]["cop_mm"])
            assert np.abs(cop_l * [1.0, 1.0, -1.0] - cop_r).max() < 0.05, (load, pair)
        for name, force in r["ligaments_N"].items():
            assert lv["ligaments_N"][name] == pytest.approx(force, rel=2e-3, abs=0.05), (load, name)
        t_r, t_l = np.array(r["tibia"]["translation_mm"]), np.array(lv["tibia"]["translation_mm"])
        assert np.abs(t_l * [1.0, 1.0, -1.0] - t_r).max() < 5e-3, load
        for angle, value in r["tibia"]["rotation_deg"].items():  # clinical angles: the same signs
            assert lv["tibia"]["rotation_deg"][angle] == pytest.approx(value, abs=0.01), (load, angle)


def _level_forces(level: dict) -> dict[str, float]:
    return {pair: level["contact"][pair]["force_N"] for pair in ("tf_medial", "tf_lateral")}


def test_a_study_started_from_its_own_level_states_is_already_at_equilibrium(reduced_compression, tmp_path):
    """Every converged level keeps its state (``levels/compression_VALUE.state.npz``). A study
    started from them on the same mesh (``start_from``) starts each level at its equilibrium:
    no Newton iteration beyond tightening, and the levels are the study's."""
    from warpknee.knee.transfer import level_state_file
    from warpknee.studies.compression import run_compression

    out, ref = reduced_compression
    for value in (20.0, 250.0):
        assert level_state_file(out, "compression", value).exists()
    lines: list[str] = []
    again = run_compression(
        reduced_knee(),
        tmp_path,
        max_force_N=250.0,
        levels=1,
        progress=lines.append,
        maps_at=(),
        start_from=out,
        verbose=True,
    )
    assert again["meta"]["completed"] and again["meta"]["start_from"] == str(out)
    for level, done in zip(again["levels"], ref["levels"], strict=True):
        assert level["start_from"].endswith(f"compression_{done['axial_force_N']:07.1f}.state.npz")
        assert level["newton_iterations"] <= 2, level["newton_iterations"]
        assert level["tightened"] and level["tibia_balance"]["relative"] < 1e-6
        for pair, force in _level_forces(done).items():
            assert _level_forces(level)[pair] == pytest.approx(force, rel=1e-4, abs=1e-3), pair
    assert any("start state" in ln for ln in lines), lines  # verbose: the carried-over state is a logged step


def _compression_whose_starts_fail(reduced_compression, tmp_path, monkeypatch, fails) -> tuple[dict, list]:
    """The reduced compression started from ``reduced_compression``'s level states, with every
    traverse whose start (the step logged before it) ``fails`` names failing at its first pass
    as the traverse logs one. Returns the summary and the traverses asked for, as (start,
    level, give_up_first)."""
    from warpknee.fe.newton import ConvergenceError
    from warpknee.knee.run import KneeRun
    from warpknee.studies.compression import run_compression

    out, _ = reduced_compression
    traverse, asked = KneeRun.traverse, []

    def failing(self, name, target, increments, failure="", balanced=None, give_up_first=False):
        asked.append((self.log[-1]["step"], name, give_up_first))
        if fails(self.log[-1]["step"]):
            failed = {"step": f"{name} (stabilised 1)", "failed": "stalled", "seconds": 0.0, "stabilised": True}
            self.log.append({**failed, "dissipated_Nmm": 5.0})
            raise ConvergenceError("stalled")
        return traverse(self, name, target, increments, failure, balanced, give_up_first)

    monkeypatch.setattr(KneeRun, "traverse", failing)
    s = run_compression(
        reduced_knee(), tmp_path, max_force_N=250.0, levels=1, progress=lambda *a: None, maps_at=(), start_from=out
    )
    return s, asked


def test_a_level_whose_carried_over_start_fails_is_solved_from_the_level_before(
    reduced_compression, tmp_path, monkeypatch
):
    """Where the traverse from the carried-over state and from the change fails at its first
    pass, the level is solved along the study's own path from the level before instead (the
    state before the starts put back), to the levels of the study solved along its own path,
    and its record says so (``start_failed``); no first pass is retried stiffer."""
    from warpknee.studies.levels import progress_line

    _, ref = reduced_compression
    s, asked = _compression_whose_starts_fail(
        reduced_compression, tmp_path, monkeypatch, lambda start: start.startswith("250 N (start state")
    )
    assert s["meta"]["completed"]
    first, second = s["levels"]
    assert "start_from" in first and "start_failed" not in first
    assert "start_failed" in second and "start_from" not in second
    assert second["tightened"] and second["tibia_balance"]["relative"] < 1e-6
    for pair, force in _level_forces(ref["levels"][1]).items():
        assert _level_forces(second)[pair] == pytest.approx(force, rel=1e-3), pair
    # carried over, then the change from the level before: each tried once
    assert [a for a in asked if a[1] == "250 N"] == [
        ("250 N (start state)", "250 N", True),
        ("250 N (start state, its change)", "250 N", True),
    ]
    # the failed pass is not counted among the level's stabilised solves (its path was put back)
    assert second["stabilised_solves"] == ref["levels"][1]["stabilised_solves"]
    assert second["stabilisation_dissipated_Nmm"] == pytest.approx(ref["levels"][1]["stabilisation_dissipated_Nmm"])
    if not ref["levels"][1]["stabilised_solves"]:
        assert "stabilised" not in progress_line("250 N", second, "the study's detail")


def test_starting_the_first_level_only_from_the_other_study_solves_the_others_along_the_own_path(
    reduced_compression, tmp_path
):
    """``start_from_levels="first"``: the prestrain starts from the other study's state, the levels after it
    along this mesh's own path (no start state logged for them, no failed start recorded), to
    the levels of the study solved along its own path; the choice is in the summary and an
    unknown one is refused before anything is solved."""
    from warpknee.cli.study import START_FROM_LEVELS as CLI_START_FROM_LEVELS
    from warpknee.studies.compression import run_compression
    from warpknee.studies.levels import START_FROM_LEVELS

    out, ref = reduced_compression
    assert CLI_START_FROM_LEVELS == START_FROM_LEVELS
    lines: list[str] = []
    s = run_compression(
        reduced_knee(),
        tmp_path / "first",
        max_force_N=250.0,
        levels=1,
        progress=lines.append,
        maps_at=(),
        start_from=out,
        start_from_levels="first",
        verbose=True,
    )
    assert s["meta"]["completed"] and s["meta"]["start_from_levels"] == "first"
    first, second = s["levels"]
    assert first["start_from"].endswith("compression_00020.0.state.npz")
    assert "start_from" not in second and "start_failed" not in second
    assert not any(ln.lstrip().startswith("solve 250 N (start state") for ln in lines), lines
    # verbose: the level's increments before its last have a line each (3 of at most 100 N)
    assert any(ln.lstrip().startswith("increment of 250 N at load factor 0.3333: Newton") for ln in lines), lines
    assert second["tightened"] and second["tibia_balance"]["relative"] < 1e-6
    for pair, force in _level_forces(ref["levels"][1]).items():
        assert _level_forces(second)[pair] == pytest.approx(force, rel=1e-3), pair
    with pytest.raises(ValueError, match="start_from_levels 'second'"):
        run_compression(
            reduced_knee(),
            tmp_path / "bad",
            max_force_N=250.0,
            levels=1,
            progress=lines.append,
            maps_at=(),
            start_from=out,
            start_from_levels="second",
        )
    with pytest.raises(
        ValueError, match="start_from_levels 'first' says which levels start from start_from's states, and none"
    ):
        run_compression(
            reduced_knee(),
            tmp_path / "bad",
            max_force_N=250.0,
            levels=1,
            progress=lines.append,
            maps_at=(),
            start_from_levels="first",
        )


def test_a_change_start_adds_the_start_s_step_to_this_mesh_s_level_before(reduced_compression):
    """``StartState.change_on``: this mesh's state plus the start's change since its level
    before. On the start's own mesh, from the start's level before, that is the start's level
    itself: every displacement to round-off, and the contact multipliers alike."""
    from warpknee.knee.options import KneeRunOptions
    from warpknee.knee.run import KneeRun
    from warpknee.knee.transfer import LEVEL_MATCHING, StartState, level_state_file

    out, ref = reduced_compression
    before, after = (
        StartState.read(level_state_file(out, "compression", v), ref["meta"], v, "level", LEVEL_MATCHING)
        for v in (20.0, 250.0)
    )
    run = KneeRun.start(reduced_knee(), KneeRunOptions())
    loads = run.loads(axial_N=250.0)
    run.set_state(before.state_on(run, loads)[0])
    state, record = after.change_on(run, before, loads)
    direct, _ = after.state_on(run, loads)
    assert np.abs(direct["u"] - run.solver.u).max() > 0.1  # mm: the level's change is not nothing
    assert np.abs(state["u"] - direct["u"]).max() < 1e-9 * np.abs(direct["u"]).max()
    assert sum(lam.max() for lam in direct["multipliers"]) > 0.0
    for lam, lam_direct in zip(state["multipliers"], direct["multipliers"], strict=True):
        np.testing.assert_allclose(lam, lam_direct, rtol=1e-9, atol=1e-9 * lam_direct.max())
    assert record["change_since"] == str(before.path)


def test_a_level_whose_carried_over_start_fails_starts_from_the_level_before_plus_the_change(
    reduced_compression, tmp_path, monkeypatch
):
    """Where the carried-over state's first pass fails, the level starts next from this mesh's
    level before plus the start's change since its own level before (``StartState.change_on``),
    and its record says so (``start_from_change_since``); the failed pass is not one of its
    stabilised solves, and the level is the study's."""
    _, ref = reduced_compression
    s, asked = _compression_whose_starts_fail(
        reduced_compression, tmp_path, monkeypatch, lambda start: start == "250 N (start state)"
    )
    starts = [a[0] for a in asked]
    assert s["meta"]["completed"]
    first, second = s["levels"]
    assert "start_from_change_since" not in first  # the first level has no level before
    assert second["start_from_change_since"].endswith("compression_00020.0.state.npz")
    assert "start_failed" not in second and second["start_from"]
    assert "250 N (start state, its change)" in starts
    assert second["stabilised_solves"] >= 1 and second["newton_iterations"] <= 4  # the change's traverse only
    assert second["tightened"] and second["tibia_balance"]["relative"] < 1e-6
    for pair, force in _level_forces(ref["levels"][1]).items():
        assert _level_forces(second)[pair] == pytest.approx(force, rel=1e-4, abs=1e-3), pair


@pytest.mark.slow  # over 15 s on 2 cores: run with -m slow
def test_after_a_level_whose_carried_over_start_failed_the_change_is_tried_first(
    reduced_compression, tmp_path, monkeypatch
):
    """Once a level's carried-over state has failed (here the prestrain's, solved then along
    the own path), the meshes have parted, and the next level starts from this mesh's level
    before plus the start's change, without trying the carried-over state first."""
    _, ref = reduced_compression
    s, asked = _compression_whose_starts_fail(
        reduced_compression, tmp_path, monkeypatch, lambda start: start == "prestrain (start state)"
    )
    starts = [a[0] for a in asked]
    first, second = s["levels"]
    assert "start_failed" in first
    assert second["start_from_change_since"] and "250 N (start state)" not in starts
    assert starts.count("250 N (start state, its change)") == 1
    for pair, force in _level_forces(ref["levels"][1]).items():
        assert _level_forces(second)[pair] == pytest.approx(force, rel=1e-4, abs=1e-3), pair


def test_a_study_start_of_another_study_or_missing_level_is_a_clear_error(reduced_compression, tmp_path):
    """Before anything is solved: a level the start lacks, or a start solved under another
    quadriceps tone, is refused with the file and what differs."""
    from warpknee.knee.options import KneeRunOptions
    from warpknee.studies.compression import run_compression

    out, _ = reduced_compression
    quiet = lambda *a: None  # noqa: E731
    with pytest.raises(FileNotFoundError, match=r"compression_00500.0.state.npz: no final state to start from"):
        run_compression(
            reduced_knee(), tmp_path, max_force_N=500.0, levels=2, progress=quiet, maps_at=(), start_from=out
        )
    with pytest.raises(
        ValueError,
        match=r"compression_00020.0.state.npz: a state of another computation: "
        r"quadriceps_tone_N 20.0 \(here 30.0\)",
    ):
        run_compression(
            reduced_knee(),
            tmp_path,
            max_force_N=250.0,
            levels=1,
            progress=quiet,
            maps_at=(),
            options=KneeRunOptions(quadriceps_tone_N=30.0),
            start_from=out,
        )
    assert not (tmp_path / "summary.json").exists()


@pytest.mark.slow  # over half a minute on 2 cores: run with -m slow
def test_a_start_of_a_knee_of_other_dimensions_is_taken_when_asked_and_reaches_this_knees_equilibrium(
    reduced_compression, tmp_path
):
    """With ``other_dimensions`` the states of the 8 deg knee start the 5 deg knee's levels:
    the study keeps which dimensions differed, and each level, solved from there, is this
    knee's equilibrium: balanced and tightened, with contact forces near those of the same
    study solved from nothing, and farther from the 8 deg knee's. The flatter medial plateau
    moves load from the medial meniscus onto the exposed cartilage (11.6 against 14.8 N at the
    prestrain, 63.3 against 67.8 N at 250 N, solved from nothing), while the tibia turns by
    about the same (2.0 and 2.1 deg internal at the prestrain). Near, not equal: frictionless
    axial rotation lets the two starts settle a little apart, each balanced to 1e-9 of the
    load."""
    from warpknee.studies.compression import run_compression

    out, eight = reduced_compression
    quiet = lambda *a: None  # noqa: E731
    s = run_compression(
        reduced_knee(medial_slope_deg=5.0),
        tmp_path / "carried",
        max_force_N=250.0,
        levels=1,
        progress=quiet,
        maps_at=(),
        start_from=out,
        other_dimensions=True,
    )
    own = run_compression(
        reduced_knee(medial_slope_deg=5.0), tmp_path / "own", max_force_N=250.0, levels=1, progress=quiet, maps_at=()
    )
    assert s["meta"]["completed"] and s["meta"]["start_from_other_dimensions"] == "medial_slope_deg 8.0 (here 5.0)"
    assert "start_from_other_dimensions" not in own["meta"]
    for level, ref, start in zip(s["levels"], own["levels"], eight["levels"], strict=True):
        assert level["tightened"] and level["tibia_balance"]["relative"] < 1e-6
        assert level["newton_iterations"] > 0  # the 8 deg state is no equilibrium of this knee
        for pair, force in _level_forces(ref).items():
            assert _level_forces(level)[pair] == pytest.approx(force, rel=0.05), pair
        turn = level["tibia"]["rotation_deg"]["internal"]
        assert abs(turn - ref["tibia"]["rotation_deg"]["internal"]) < 0.5
        exposed = [lv["contact"]["pairs"]["tf_medial"]["force_N"] for lv in (level, ref, start)]
        assert abs(exposed[0] - exposed[2]) > 2.0 * abs(exposed[0] - exposed[1])


def test_a_start_of_a_knee_of_other_dimensions_is_refused_by_name(reduced_compression, tmp_path):
    """A level starts only from a state of a knee of the same dimensions, all of them compared:
    the study's record names only those that differ from the defaults of the day, so a changed
    default would otherwise pass for the same knee. The error names each dimension that differs;
    a state that does not keep its dimensions (written before states did) is checked by its
    fingerprint, recomputed from this knee's dimensions at the state's named resolution."""
    from warpknee.knee.transfer import LEVEL_MATCHING, StartState, level_state_file
    from warpknee.store.checkpoint import read_checkpoint, write_checkpoint
    from warpknee.studies.compression import run_compression

    out, summary = reduced_compression
    quiet = lambda *a: None  # noqa: E731
    with pytest.raises(
        ValueError,
        match=r"compression_00020.0.state.npz: a state of a knee of other dimensions or tissues: "
        r"medial_slope_deg 8.0 \(here 5.0\)$",
    ):
        run_compression(
            reduced_knee(medial_slope_deg=5.0),
            tmp_path,
            max_force_N=250.0,
            levels=1,
            progress=quiet,
            maps_at=(),
            start_from=out,
        )
    assert not (tmp_path / "summary.json").exists()

    knee, other = reduced_knee(), reduced_knee(medial_slope_deg=5.0)
    meta, path = summary["meta"], level_state_file(out, "compression", 20.0)
    arrays, info = read_checkpoint(path)
    assert info["dimensions"] == knee.spec.dimensions.to_dict()
    assert info["resolution"] == json.loads(json.dumps(REDUCED.to_dict()))  # as JSON keeps it: lists
    legacy = {k: v for k, v in info.items() if k not in ("dimensions", "resolution")}
    simplified = RESOLUTIONS["simplified"].to_dict()
    old = tmp_path / "old.state.npz"
    write_checkpoint(old, arrays, {**legacy, "model": "simplified", "knee_fingerprint": knee.fingerprint(simplified)})
    assert StartState.read(old, meta, 20.0, "level", LEVEL_MATCHING, knee).model == "simplified"
    with pytest.raises(
        ValueError,
        match=rf"old.state.npz: a state of a knee of other dimensions or tissues \(its fingerprint "
        rf"{knee.fingerprint(simplified)}; this knee's dimensions at the simplified "
        rf"resolution give {other.fingerprint(simplified)}\)",
    ):
        StartState.read(old, meta, 20.0, "level", LEVEL_MATCHING, other)
    assert knee.fingerprint(simplified) != knee.fingerprint() == info["knee_fingerprint"]
    write_checkpoint(old, arrays, legacy)  # the reduced resolution is looked up by its name
    assert StartState.read(old, meta, 20.0, "level", LEVEL_MATCHING, knee).model == "reduced"
    write_checkpoint(old, arrays, {**legacy, "model": "custom"})  # a resolution with no name to look it up by
    with pytest.raises(ValueError, match=r"a state of a 'custom' knee that does not say its dimensions"):
        StartState.read(old, meta, 20.0, "level", LEVEL_MATCHING, knee)


@pytest.mark.slow  # 30 s; the transfer across meshes runs in CI with the stance instant's (test_driver)
def test_a_finer_knee_started_from_the_coarse_study_converges_near_it(reduced_compression, tmp_path):
    """The reduced knee's compression solved again on a finer mesh of the same knee, each level
    started from the coarse study's state at that level (the deformation and contact pressures
    interpolated, the bodies' poses copied): every level converges and is tightened, the
    tibia's balance holds to 1e-6, and the contact forces are the coarse knee's within a few
    per cent (the meshes differ)."""
    from warpknee.studies.compression import run_compression

    out, ref = reduced_compression
    fine = _reduced_finer()
    assert fine.mesh.n_elements > 1.4 * reduced_knee().mesh.n_elements
    s = run_compression(
        fine, tmp_path, max_force_N=250.0, levels=1, progress=lambda *a: None, maps_at=(), start_from=out
    )
    assert s["meta"]["completed"], s["meta"]["message"]
    for level, done in zip(s["levels"], ref["levels"], strict=True):
        assert level["tightened"] and level["tibia_balance"]["relative"] < 1e-6
        assert level["start_from"]
        for pair, force in _level_forces(done).items():
            assert _level_forces(level)[pair] == pytest.approx(force, rel=0.08), (level["axial_force_N"], pair)
