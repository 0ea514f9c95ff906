"""The package's layers, as a contract: imports point down, never in a circle, public names only.

The layers, bottom to top (docs/structure.md, "Layers"; ../DESIGN.md section 1):

    config, mesh, kinematics, runtime, traced, io, parallel  ->  aero, structure  ->  coupling
    ->  sensitivity  ->  plots, animation, runs  ->  optimize, sweep, openmdao  ->  verification  ->  cli
    ->  __main__ (``python -m flapshell``)

A module may import modules of its own layer or of a lower one, ``aero`` and ``structure``
not each other, and no module imports another module's underscore names. Function-level
imports of flapshell modules are not allowed (an import inside a function hides a dependency
from this check); function-level imports of other packages only where listed below, each
with its reason. Every import of every module of the package is read from its source, so
the check needs no import of the package.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "flapshell"

#: top-level module or subpackage -> layer (higher imports lower)
LAYERS = {
    "__init__": 0, "config": 0, "mesh": 0, "kinematics": 0, "runtime": 0, "traced": 0, "io": 0,
    "parallel": 0,
    "aero": 1, "structure": 1,
    "coupling": 2,
    "sensitivity": 3,
    "plots": 4, "animation": 4, "runs": 4,
    "optimize": 5, "sweep": 5, "openmdao": 5,
    "verification": 6,
    "cli": 7,
    "__main__": 8,
}
#: pairs of the same layer that must not import each other
INDEPENDENT = {("aero", "structure"), ("structure", "aero"), ("plots", "runs"), ("animation", "runs"),
               ("optimize", "sweep"), ("optimize", "openmdao"), ("sweep", "openmdao"), ("openmdao", "sweep")}
#: function-level imports of other packages that are allowed: (module, imported) -> reason
LOCAL_IMPORTS: dict[tuple[str, str], str] = {
    ("flapshell.parallel", "distributed"): "optional extra flapshell[dask]: imported only when a scheduler is named",
    ("flapshell.animation", "imageio.v2"): "optional extra flapshell[animate]: imported only when an MP4 is written",
    ("flapshell.animation", "imageio_ffmpeg"): "optional extra flapshell[animate]: imported to find its ffmpeg "
                                               "executable (an MP4, else the GIF fallback)",
}


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _resolve(module: str, node: ast.ImportFrom) -> str:
    """The absolute module name of a relative ``from . import x`` in ``module``."""
    if not node.level:
        return node.module or ""
    is_pkg = MODULES[module].name == "__init__.py"
    base = module.split(".")
    base = base if is_pkg else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str):
    """(imported module, names, lineno, at top level) of every import in ``module``."""
    tree = ast.parse(MODULES[module].read_text())
    top = {id(n) for n in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, [], node.lineno, id(node) in top
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(module, node)
            names = [a.name for a in node.names]
            # ``from flapshell.x import y`` where y is a module of the package
            subs = [f"{target}.{n}" for n in names if f"{target}.{n}" in MODULES]
            if subs:
                for s in subs:
                    yield s, [], node.lineno, id(node) in top
                names = [n for n in names if f"{target}.{n}" not in MODULES]
            if names or not subs:
                yield target, names, node.lineno, id(node) in top


def _where(module: str) -> str:
    path = MODULES[module]
    return str(path.relative_to(PACKAGE.parent)) if path.is_relative_to(PACKAGE.parent) else str(path)


def _room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _package_edges():
    for mod in MODULES:
        for target, names, line, top in _imports(mod):
            if target == "flapshell" or target.startswith("flapshell."):
                yield mod, target, names, line, top


def test_every_module_is_in_a_layer():
    rooms = {_room(m) for m in MODULES}
    assert rooms <= set(LAYERS), sorted(rooms - set(LAYERS))


def test_imports_point_down():
    bad = []
    for mod, target, _, line, _ in _package_edges():
        a, b = _room(mod), _room(target)
        if a == b:
            continue
        if LAYERS[b] > LAYERS[a] or (a, b) in INDEPENDENT:
            bad.append(f"{_where(mod)}:{line}: {mod} ({a}, layer {LAYERS[a]}) "
                       f"imports {target} ({b}, layer {LAYERS[b]})")
    assert not bad, "\n".join(bad)


def test_no_import_cycles():
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for mod, target, _, _, _ in _package_edges():
        if target in MODULES and target != mod:
            graph[mod].add(target)
    # a package's __init__ re-exports its modules: the edge package -> module is not a cycle
    # when the module imports a sibling, so drop the edges from a package to its own modules
    for mod in graph:
        if MODULES[mod].name == "__init__.py":
            graph[mod] = {t for t in graph[mod] if not t.startswith(mod + ".")}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                cycle = stack[stack.index(t):] + [t]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_no_module_takes_another_modules_private_names():
    bad = [f"{_where(mod)}:{line}: {mod} imports {n} from {target}"
           for mod, target, names, line, _ in _package_edges() if target != mod
           for n in names if n.startswith("_") and not n.startswith("__")]
    assert not bad, "\n".join(bad)


def test_imports_are_at_the_top_of_the_module():
    bad = []
    for mod in MODULES:
        for target, _, line, top in _imports(mod):
            if top:
                continue
            if (mod, target) in LOCAL_IMPORTS:
                continue
            bad.append(f"{_where(mod)}:{line}: function-level import of {target}")
    assert not bad, "\n".join(bad)


def test_the_check_sees_a_violation(tmp_path, monkeypatch):
    """The contract can fail: an upward import written into a copy of a bottom module is found."""
    fake = tmp_path / "mesh.py"
    fake.write_text(MODULES["flapshell.mesh"].read_text() + "\nfrom flapshell.runs import run_rigid\n"
                    "from flapshell.coupling.step import _extrapolate\n")
    monkeypatch.setitem(MODULES, "flapshell.mesh", fake)
    with pytest.raises(AssertionError, match="flapshell.mesh .mesh, layer 0. imports flapshell.runs"):
        test_imports_point_down()
    with pytest.raises(AssertionError, match="imports _extrapolate"):
        test_no_module_takes_another_modules_private_names()
