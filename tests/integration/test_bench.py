"""The benchmarks run end to end on tiny sizes (they measure; nothing here checks timings)."""

import pytest

from warpknee.bench.kernels import run_kernel_bench
from warpknee.bench.solver import run_solver_bench


def test_kernel_bench_runs(tmp_path, capsys):
    data = run_kernel_bench(sizes=[64], peer=True, out=str(tmp_path / "k.json"), repeat=1)
    assert data["rows"][0]["neo-hookean"]["hex_per_s"] > 0 and data["rows"][0]["skfem"]["hex_per_s"] > 0
    assert "Hexahedra per second" in capsys.readouterr().out


def test_solver_bench_runs(tmp_path):
    data = run_solver_bench(sizes=[600], out=str(tmp_path / "s.json"))
    assert {r["solver"] for r in data["rows"]} == {"pcg (block-jacobi)", "pcg (amg)", "direct (SuperLU)"}
    assert all(r["difference_to_first"] < 1e-6 for r in data["rows"])


def test_bench_json_is_stamped_and_becomes_the_docs_tables(tmp_path, capsys):
    """``--out``'s JSON keeps the printed tables with the date, commit, machine and Warp version,
    and ``warpknee bench markdown`` writes them as docs/benchmarks.md's tables."""
    import datetime
    import json

    import warp as wp

    from warpknee.cli import main

    out = tmp_path / "s.json"
    run_solver_bench(sizes=[600], out=str(out))
    data = json.loads(out.read_text())
    assert data["stamp"]["date"] == datetime.date.today().isoformat() and data["stamp"]["warp"] == wp.__version__
    assert data["stamp"]["commit"] and data["tables"][0]["header"][0]
    capsys.readouterr()
    assert main(["bench", "markdown", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"commit `{data['stamp']['commit']}`" in text and f"Warp {wp.__version__}" in text
    row = data["tables"][0]["rows"][0]
    assert "| " + " | ".join(row) + " |" in text and f"### {data['tables'][0]['title']}" in text
    assert main(["bench", "markdown", str(tmp_path / "missing.json")]) == 2


def test_contact_bench_runs_the_runs_asked_for(tmp_path):
    """One run (here only the augmented one, as ``--augmentation on`` asks) on a tiny pair of
    blocks: it is reported, saved, and its augmentation closes the gap to the tolerance."""
    import json

    from warpknee.bench.contact import run_contact_bench

    data = run_contact_bench(out=str(tmp_path / "c.json"), sizes=[300], augment=(True,))
    assert [r["augmentation"] for r in data["runs"]] == [True]
    run = data["runs"][0]
    assert run["augmentations"] >= 1 and run["max_penetration_mm"] < 0.01
    assert data["segments_per_s"] > 0
    assert json.loads((tmp_path / "c.json").read_text())["runs"][0]["augmentation"] is True


def test_ordering_bench_factorises_the_knee_tangent_every_way(tmp_path, capsys):
    """Both SuperLU orderings and PARDISO (where installed) factorise the simplified knee's
    first tangent and solve it to round-off."""
    from warpknee.bench.ordering import VARIANTS, run_ordering_bench
    from warpknee.fe.linear import pardiso

    data = run_ordering_bench("simplified", repeat=1, out=str(tmp_path / "o.json"))
    expected = [label for label, o in VARIANTS if o["backend"] == "superlu" or pardiso.available()]
    assert [r["variant"] for r in data["rows"]] == expected and len(expected) >= 2
    assert all(r["fill"] > data["dofs"] and r["relative_residual"] < 1e-9 for r in data["rows"])
    assert "Factorising the simplified knee's first tangent" in capsys.readouterr().out


def test_ordering_bench_reads_a_study_checkpoint(tmp_path, capsys):
    """``--state``: the tangent at the state a passive study's checkpoint holds (here the
    simplified knee's reference state, loaded by its prestrain); a checkpoint of another knee
    is an error that names the file and the field."""
    import numpy as np

    from warpknee.bench.ordering import run_ordering_bench
    from warpknee.fe.linear import pardiso
    from warpknee.knee.model import Knee
    from warpknee.knee.options import KneeRunOptions
    from warpknee.knee.run import KneeRun
    from warpknee.store.checkpoint import write_checkpoint

    run = KneeRun.start(Knee.parametric("simplified"), KneeRunOptions())
    run.solver.loads = run.loads(axial_N=100.0)
    run.solver.loads.prestrain = 1.0
    write_checkpoint(tmp_path / "levels.partial.npz", run.snapshot(), {})
    data = run_ordering_bench("simplified", repeat=1, state=str(tmp_path / "levels.partial.npz"))
    assert data["state"].endswith("levels.partial.npz") and len(data["rows"]) >= 2
    assert all(r["relative_residual"] < 1e-9 for r in data["rows"])
    assert "tangent at" in capsys.readouterr().out
    if not pardiso.available():
        with pytest.raises(RuntimeError, match="no variant to run"):
            run_ordering_bench("simplified", repeat=1, state=str(tmp_path / "levels.partial.npz"), superlu=False)
    arrays = run.snapshot()
    arrays["u"] = np.zeros((3, 3))
    write_checkpoint(tmp_path / "other.npz", arrays, {})
    with pytest.raises(ValueError, match=r"other.npz: not a passive study's checkpoint .*field 'u'"):
        run_ordering_bench("simplified", repeat=1, state=str(tmp_path / "other.npz"))


@pytest.mark.slow
def test_stance_bench_measures_a_fresh_run_and_profiles_it(tmp_path, capsys):
    """``warpknee bench stance`` on the reduced knee at 5 %: a row with its iterations and
    seconds, the profile's top entries, stamped JSON; a folder already measured is refused."""
    import json

    from warpknee.cli import main

    out = tmp_path / "bench"
    args = ["bench", "stance", "--model", "reduced", "--instants", "5", "--mode", "local", "--profile"]
    assert main([*args, "--out", str(out)]) == 0
    data = json.loads((out / "bench.json").read_text())
    (row,) = data["instants"]
    assert row["stance_pct"] == 5.0 and row["factorisations"] >= row["newton_iterations"] > 0
    assert len(data["profile"]) == 20 and data["profile"][0]["own_s"] >= data["profile"][-1]["own_s"]
    assert data["stamp"]["commit"] and (out / "run" / "summary.json").is_file()
    assert "Profile: the functions with the most time of their own" in capsys.readouterr().out
    assert main([*args, "--out", str(out)]) == 2  # a benchmark measures a fresh run
    assert "a benchmark measures a fresh run" in capsys.readouterr().err
