"""The library's layering: no import cycle, and every module imports only modules of its own or
lower layers (the README's "Library layout" table). Function-level (lazy) imports count: they
hide a cycle, they do not remove it."""

import ast
import os

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PKG = os.path.join(REPO, "dfmjax")

#: layer of every module (a package stands for all of its submodules), bottom-up
LAYERS = {
    "base": ["errors", "cache", "parallel", "cli", "codekey", "progress"],
    "geometry": ["mesh", "spectral", "geodesic", "orientation", "surface", "remesh", "descriptors",
                 "map_energy", "subdivide"],
    "data": ["datasets", "synthetic", "perturb", "deform", "perturb_dataset", "stress_sets", "batching", "metrics", "consensus",
             "splits"],
    "differentiable": ["features", "fmaps", "losses", "point_loss", "unsupervised", "pointmaps", "pruned_nn", "zoomout",
                       "refine"],
    "assembly": ["model", "train_config", "train_step", "train", "checkpoint", "distributed", "adapt", "alignment", "inference",
                 "records", "evaluation", "preflight", "viz", "baselines", "comparison", "robustness", "reporting",
                 "reporting_demo", "rerender", "pretrained", "cli_match", "generalisation", "candidates", "cli_refine",
                 "cli_train", "cli_adapt", "cli_eval", "scoring", "configs", "match_result", "match_run", "proxy",
                 "proxy_cost", "partial", "point_cloud"],
}
ORDER = list(LAYERS)
LAYER_OF = {m: layer for layer, mods in LAYERS.items() for m in mods}


def _modules():
    """``{dotted name: path}`` of every module of the library."""
    out = {}
    for root, dirs, files in os.walk(PKG):
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        for f in files:
            if f.endswith(".py"):
                rel = os.path.relpath(os.path.join(root, f), REPO)[:-3].replace(os.sep, ".")
                out[rel[: -len(".__init__")] if rel.endswith(".__init__") else rel] = os.path.join(root, f)
    return out


def _imports(path, name, modules):
    """Library modules imported anywhere in the file (top level or inside functions)."""
    tree = ast.parse(open(path).read())
    pkg = name if path.endswith("__init__.py") else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = pkg.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
            targets = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in modules:  # `from dfmjax.x import name` -> dfmjax.x
                t = t.rpartition(".")[0]
            if t and t != "dfmjax" and t != name:
                found.add(t)
    return found


def _top(name):
    """``dfmjax.features.kpconv`` -> ``features``."""
    return name.split(".")[1] if name.count(".") else ""


@pytest.fixture(scope="module")
def graph():
    mods = _modules()
    return {n: _imports(p, n, mods) for n, p in mods.items()}


def test_every_module_has_a_layer(graph):
    missing = sorted({_top(n) for n in graph if _top(n) and _top(n) not in LAYER_OF})
    assert not missing, f"modules without a layer (add them to LAYERS and to the README's table): {missing}"


def test_no_module_imports_a_higher_layer(graph):
    bad = []
    for n, deps in graph.items():
        if not _top(n):
            continue
        mine = ORDER.index(LAYER_OF[_top(n)])
        for d in sorted(deps):
            if _top(d) != _top(n) and ORDER.index(LAYER_OF[_top(d)]) > mine:
                bad.append(f"{n} ({LAYER_OF[_top(n)]}) imports {d} ({LAYER_OF[_top(d)]})")
    assert not bad, "\n".join(bad)


def test_no_import_cycle(graph):
    """Between top-level modules (a package counts as one), so a cycle through lazy imports shows."""
    edges = {}
    for n, deps in graph.items():
        if _top(n):
            edges.setdefault(_top(n), set()).update(_top(d) for d in deps if _top(d) and _top(d) != _top(n))
    state, stack, cycles = {}, [], []

    def visit(u):
        state[u] = 1
        stack.append(u)
        for v in sorted(edges.get(u, ())):
            if state.get(v) == 1:
                cycles.append(" -> ".join(stack[stack.index(v):] + [v]))
            elif v not in state:
                visit(v)
        stack.pop()
        state[u] = 2

    for u in sorted(edges):
        if u not in state:
            visit(u)
    cycles = [c for c in cycles if c not in KNOWN_CYCLES]
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_readme_layer_table_matches(graph):
    """Every module the README's layer table names sits in that layer here, and every layer row
    names all of its modules."""
    readme = open(os.path.join(REPO, "README.md")).read()
    table = readme.split("## Library layout", 1)[1].split("\n## ", 1)[0]
    rows = [ln for ln in table.splitlines() if ln.startswith("| ") and not ln.startswith("| layer")]
    named = {}
    for ln in rows:
        layer_cell, mods_cell = [c.strip() for c in ln.strip().strip("|").split("|")][:2]
        layer = layer_cell.split(" (")[0].strip()
        for m in [w.strip("`/") for w in mods_cell.split("`")[1::2]]:
            if m in LAYER_OF:
                named[m] = layer
    assert set(named) == set(LAYER_OF), sorted(set(LAYER_OF) ^ set(named))
    wrong = {m: (named[m], LAYER_OF[m]) for m in named if named[m] != LAYER_OF[m]}
    assert not wrong, wrong


#: Import cycles allowed (none: keep it so).
KNOWN_CYCLES: set = set()

#: Modules allowed over the limit for now, with the reason (the list should only shrink).
KNOWN_LONG: dict = {}  # module -> why it may stay long


def test_no_library_module_over_about_500_lines():
    long = {}
    for n, p in _modules().items():
        n_lines = sum(1 for _ in open(p))
        if n_lines > 550 and n not in KNOWN_LONG:
            long[n] = n_lines
    assert not long, long
