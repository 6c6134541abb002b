"""Imports run down the layers only, only simulate/design/cli import the simulator, no cycles.

Every import of every module under ``src/dishsurf`` is read with ``ast``: at module
level and inside functions, ``import x`` and ``from x import y``, relative imports
resolved. The order is :data:`dishsurf.layers.LAYERS`. Cycles are looked for with the
imports inside functions counted too: a deferred import still ties two modules
together (each needs the other to work), it only hides the tie until run time. The
checker is shown failing on planted packages written to ``tmp_path``.
"""

from __future__ import annotations

import ast
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest

import dishsurf
from dishsurf.layers import LAYERS, SIMULATE_IMPORTERS, layer_of

SRC = Path(dishsurf.__file__).parent


@dataclass(frozen=True)
class Import:
    """One import statement's target inside the package."""

    source: str
    target: str
    line: int
    in_function: bool

    def __str__(self):
        where = "inside a function" if self.in_function else "at module level"
        return f"{self.source} -> {self.target} (line {self.line}, {where})"


def _module_names(root):
    """Dotted name of every module file under the package folder ``root``."""
    names = {}
    for path in sorted(root.rglob("*.py")):
        parts = path.relative_to(root.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names[".".join(parts)] = path
    return names


def _resolve(module, is_package, node):
    """Absolute name a ``from ... import`` refers to (relative levels resolved)."""
    if not node.level:
        return node.module
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, node.module] if node.module else base)


def _nearest_module(name, modules):
    """``name`` or the nearest package above it that is a module of the tree."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def _walk(tree):
    """(node, inside a function) for every node of a module."""
    stack = [(tree, False)]
    while stack:
        node, in_function = stack.pop()
        yield node, in_function
        inner = in_function or isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
        stack.extend((child, inner) for child in ast.iter_child_nodes(node))


def read_imports(root):
    """Every import, within the package at ``root``, of every module under it.

    Parameters
    ----------
    root : Path
        The package folder (the one holding the top ``__init__.py``).

    Returns
    -------
    modules : set of str
        Dotted names of the modules.
    imports : list of Import
    """
    files = _module_names(root)
    top = root.name
    imports = []
    for module, path in files.items():
        is_package = path.name == "__init__.py"
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node, in_function in _walk(tree):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(module, is_package, node)
                # ``from pkg import name``: the submodule when ``name`` is one.
                targets = [
                    f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names
                ]
            else:
                continue
            for target in dict.fromkeys(targets):  # one entry per module a statement names
                if target == top or target.startswith(top + "."):
                    found = _nearest_module(target, files)
                    imports.append(Import(module, found, node.lineno, in_function))
    return set(files), imports


def layer_violations(modules, imports, *, layers=LAYERS, guarded=None, allowed=()):
    """What breaks the layering: unplaced modules, upward imports, guarded imports.

    Parameters
    ----------
    modules : set of str
    imports : list of Import
    layers : tuple of tuple of str
        The order, lowest first (see :func:`dishsurf.layers.layer_of`).
    guarded : str, optional
        A package that only ``allowed`` packages may import.
    allowed : tuple of str
        Package prefixes allowed to import ``guarded``.

    Returns
    -------
    list of str
        One line per problem; empty when the layering holds.
    """
    problems = [f"{m} is in no layer" for m in sorted(modules) if layer_of(m, layers) is None]

    def under(name, prefix):
        return name == prefix or name.startswith(prefix + ".")

    for imp in imports:
        low, high = layer_of(imp.target, layers), layer_of(imp.source, layers)
        if low is not None and high is not None and low > high:
            problems.append(f"upward import, layer {high} -> {low}: {imp}")
        if (
            guarded
            and under(imp.target, guarded)
            and not any(under(imp.source, a) for a in allowed)
        ):
            problems.append(f"only {', '.join(allowed)} may import {guarded}: {imp}")
    return problems


def import_cycles(imports, *, key=lambda name: name):
    """Import cycles: strongly connected groups of more than one node (Tarjan).

    Parameters
    ----------
    imports : list of Import
    key : callable
        Maps a module to its node (the module itself, or its package).

    Returns
    -------
    list of list of str
        The nodes of each cycle, sorted.
    """
    graph = {}
    for imp in imports:
        a, b = key(imp.source), key(imp.target)
        if a != b:
            graph.setdefault(a, set()).add(b)
            graph.setdefault(b, set())
    index, low, on_stack, stack, found = {}, {}, set(), [], []
    counter = [0]

    def visit(v):  # recursion depth is bounded by the package's ~100 modules
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                found.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _subpackage(name):
    """``dishsurf.surface.fit`` -> ``dishsurf.surface``; the package itself stays."""
    return ".".join(name.split(".")[:2])


# ------------------------------------------------------------------- the package


@pytest.fixture(scope="module")
def package():
    return read_imports(SRC)


def test_every_module_is_in_a_layer_and_imports_run_down(package):
    modules, imports = package
    problems = layer_violations(
        modules, imports, guarded="dishsurf.simulate", allowed=SIMULATE_IMPORTERS
    )
    assert not problems, "\n".join(problems)


def test_no_import_cycles_between_modules(package):
    _, imports = package
    assert import_cycles(imports) == []


def test_no_import_cycles_between_subpackages(package):
    # Within one layer, two packages must not need each other either (the imports of
    # a package's own modules among themselves are not edges here).
    _, imports = package
    between = [i for i in imports if _subpackage(i.source) != "dishsurf"]
    assert import_cycles(between, key=_subpackage) == []


def test_the_reader_sees_function_level_and_relative_imports(package):
    _, imports = package
    # structure must not reach io, and does not; the simulator's function-level
    # imports of io (scenarios -> io.epoch) are read.
    seen = {(i.source, i.target, i.in_function) for i in imports}
    assert ("dishsurf.simulate.scenarios", "dishsurf.io.epoch", True) in seen
    assert ("dishsurf.surface.modes", "dishsurf.structure.loads", False) in seen


# -------------------------------------------------------------- planted failures


def _plant(tmp_path, files):
    root = tmp_path / "fake"
    for name, text in {"__init__.py": "", **files}.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
    return root


FAKE_LAYERS = (("fake",), ("fake.low",), ("fake.mid", "fake.sim"), ("fake.high",))


def test_a_planted_upward_import_is_reported(tmp_path):
    root = _plant(
        tmp_path,
        {
            "low.py": """
                def helper():
                    from .high import thing  # upward, hidden in a function
                    return thing
            """,
            "mid.py": "from fake import low\n",
            "high.py": "thing = 1\n",
        },
    )
    modules, imports = read_imports(root)
    problems = layer_violations(modules, imports, layers=FAKE_LAYERS)
    assert len(problems) == 1
    assert "upward import, layer 1 -> 3: fake.low -> fake.high" in problems[0]
    assert "inside a function" in problems[0]


def test_a_planted_unplaced_module_and_simulator_import_are_reported(tmp_path):
    root = _plant(
        tmp_path,
        {
            "low.py": "",
            "mid.py": "import fake.sim\n",
            "sim.py": "",
            "stray.py": "",
        },
    )
    modules, imports = read_imports(root)
    problems = layer_violations(
        modules, imports, layers=FAKE_LAYERS, guarded="fake.sim", allowed=("fake.high",)
    )
    assert problems == [
        "fake.stray is in no layer",
        "only fake.high may import fake.sim: fake.mid -> fake.sim (line 1, at module level)",
    ]


def test_a_planted_cycle_is_reported_function_level_imports_counted(tmp_path):
    root = _plant(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/a.py": "from fake.pkg import b\n",
            "pkg/b.py": """
                def late():
                    from . import c
                    return c
            """,
            "pkg/c.py": "from .a import b as _\n",
            "low.py": "",
        },
    )
    _, imports = read_imports(root)
    assert import_cycles(imports) == [["fake.pkg.a", "fake.pkg.b", "fake.pkg.c"]]
    module_level = [i for i in imports if not i.in_function]
    assert import_cycles(module_level) == []


def test_a_planted_cycle_between_packages_is_reported(tmp_path):
    root = _plant(
        tmp_path,
        {
            "one/__init__.py": "",
            "one/x.py": "from fake.two import y\n",
            "two/__init__.py": "",
            "two/y.py": "",
            "two/z.py": "from ..one.x import *\n",
        },
    )
    _, imports = read_imports(root)
    assert import_cycles(imports) == []  # no module cycle ...
    assert import_cycles(imports, key=_subpackage) == [["fake.one", "fake.two"]]  # ... packages
