"""The benchmarks run end to end on tiny sizes (they measure; nothing here checks timings)."""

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
