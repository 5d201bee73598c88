"""The package's layers (DESIGN.md, "Layout"): every import of a warpknee module runs to its own
layer or one below, never up, and no modules import each other in a circle."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

# bottom up; a tuple is one floor whose layers may import each other (without a circle)
LAYERS = [
    "kernels",
    "store",
    "model",
    "geometry",
    "fe",
    ("deck", "gait", "msk"),
    "knee",
    "report",
    "instant",
    "studies",
    "bench",
    "cli",
]


def _floor(layer: str) -> int:
    for i, entry in enumerate(LAYERS):
        if layer == entry or (isinstance(entry, tuple) and layer in entry):
            return i
    raise KeyError(layer)


def _modules() -> dict[str, Path]:
    mods = {}
    for base, prefix in ((ROOT / "warpknee", ["warpknee"]), (ROOT / "kernels", ["warpknee", "kernels"])):
        for path in base.rglob("*.py"):
            parts = prefix + list(path.relative_to(base).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = path
    return mods


def _imports(module: str, path: Path) -> set[str]:
    """The warpknee modules ``module`` imports, at its top or inside functions."""
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            names = [f"{target}.{a.name}" for a in node.names]
            out.update([target] + names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return {m for m in out if m.startswith("warpknee")}


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    graph = {}
    for m, path in mods.items():
        # ``from pkg import name`` names a module only where one exists; the package root is the
        # public facade, whose lazy attributes import nothing when a module reads __version__
        graph[m] = {t for t in _imports(m, path) if t in mods and t != "warpknee" and t != m}
    return graph


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def test_no_import_runs_up_a_layer():
    upward = []
    for m, targets in _graph().items():
        if _layer(m) is None:
            continue
        for t in targets:
            if _floor(_layer(t)) > _floor(_layer(m)):
                upward.append(f"{m} -> {t}")
    assert not upward, "imports that run up a layer:\n" + "\n".join(sorted(upward))


def test_no_import_circle():
    graph = _graph()
    # a package's __init__ re-exporting its own modules is no circle through them
    edges = {m: {t for t in ts if not m.startswith(t + ".")} for m, ts in graph.items()}
    state: dict[str, int] = {}
    circles = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for t in sorted(edges[m]):
            if state.get(t) == 1:
                circles.append(" -> ".join(stack[stack.index(t) :] + [t]))
            elif t not in state:
                visit(t, stack + [t])
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m, [m])
    assert not circles, "import circles:\n" + "\n".join(circles)


@pytest.mark.parametrize("layer", ["store", "model"])
def test_the_floor_layers_know_no_numerics_above_them(layer):
    """store/ and model/ import nothing of warpknee but their own layer and those below."""
    for m, targets in _graph().items():
        if _layer(m) == layer:
            assert all(_floor(_layer(t)) <= _floor(layer) for t in targets), m
