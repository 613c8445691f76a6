"""The layers of DESIGN.md: every module's syntax tree (imports inside functions included) is read,
and no module may import one of a higher layer, nor take part in an import cycle; package imports
inside functions are left to the command line (cli.py), where they keep the start-up short."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "vf_drake"

# Layer of every module, by the longest matching name (a package covers its submodules).
LAYERS = {
    # 0 mathematics (numpy, scipy, numba)
    "vf_drake": 0,
    "vf_drake.kinematics": 0,
    "vf_drake.redundancy": 0,
    "vf_drake.trocar": 0,
    "vf_drake.surface": 0,
    "vf_drake.fixtures": 0,
    "vf_drake.surgeon": 0,
    "vf_drake.metrics": 0,
    "vf_drake.validation": 0,
    "vf_drake.faults": 0,
    # 1 configuration
    "vf_drake.scenario": 1,
    "vf_drake.task": 1,
    "vf_drake.models": 1,
    # 2 blocks
    "vf_drake.systems": 2,
    "vf_drake.hardware": 2,
    "vf_drake.visualization": 2,
    # 3 assembly
    "vf_drake.station": 3,
    "vf_drake.masters": 3,
    "vf_drake.diagram": 3,
    # 4 applications
    "vf_drake.apps": 4,
    "vf_drake.experiments": 4,
    "vf_drake.bench": 4,
    "vf_drake.cli": 4,
}
LAZY_IMPORTS_ALLOWED = {"vf_drake.cli"}


def _modules() -> dict[str, Path]:
    out = {}
    for f in PACKAGE.rglob("*.py"):
        parts = f.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = f
    return out


MODULES = _modules()


def layer(module: str) -> int:
    """The layer of a module: that of the longest name of LAYERS it starts with."""
    best = max((k for k in LAYERS if module == k or module.startswith(k + ".")), key=len, default=None)
    if best is None or (best == "vf_drake" and module != "vf_drake"):
        raise KeyError(module)
    return LAYERS[best]


def _imports(module: str):
    """(imported module, line, inside a function) for every import of the package's own modules."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(), str(path))
    in_function = set()
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            in_function.update(id(n) for n in ast.walk(fn) if n is not fn)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([node.module] if node.module else []))
            names = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            while name and name not in MODULES:  # a name imported from a module: the module
                name = name.rpartition(".")[0]
            if name and name != module:
                yield name, node.lineno, id(node) in in_function


EDGES = {m: sorted({t for t, _, _ in _imports(m)}) for m in MODULES}


def test_every_module_has_a_layer():
    missing = []
    for m in MODULES:
        try:
            layer(m)
        except KeyError:
            missing.append(m)
    assert not missing, f"give these modules a layer in tests/test_layers.py (DESIGN.md): {missing}"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_upward_import(module):
    upward = [f"{module}:{line} imports {target} (layer {layer(target)} > {layer(module)})"
              for target, line, _ in _imports(module) if layer(target) > layer(module)]
    assert not upward, "\n".join(upward)


@pytest.mark.parametrize("module", sorted(set(MODULES) - LAZY_IMPORTS_ALLOWED))
def test_no_package_import_inside_a_function(module):
    hidden = [f"{module}:{line} imports {target} inside a function"
              for target, line, inside in _imports(module) if inside]
    assert not hidden, "\n".join(hidden)


def _cycles(edges: dict) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), leaving out a package
    and its own submodules (its __init__ importing them is not a cycle)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in edges:
        if v not in index:
            visit(v)
    family = lambda a, b: a.startswith(b + ".") or b.startswith(a + ".")  # noqa: E731
    return [c for c in out if not (len(c) == 2 and family(*c))]


def test_no_import_cycle():
    assert _cycles(EDGES) == []


def test_the_checks_catch_a_cycle_and_an_upward_import():
    """The checks themselves, on made-up modules: a cycle a -> b -> a, and a block importing the
    diagram."""
    assert _cycles({"x.a": ["x.b"], "x.b": ["x.a"], "x.c": ["x.a"]}) == [["x.a", "x.b"]]
    assert _cycles({"x": ["x.a"], "x.a": ["x"]}) == []
    assert layer("vf_drake.systems.trocar") == 2 and layer("vf_drake.diagram") == 3
    assert layer("vf_drake.station.ports") == 3 and layer("vf_drake.redundancy.kernels") == 0
    with pytest.raises(KeyError):
        layer("vf_drake.unlisted_module")
