"""The layout of the package: no import cycles (not even ones hidden in a
function-local import), no private names imported across modules, every
module importable on its own, no module over ~500 lines unless its
docstring names the one idea it holds, and no concrete class subclassing a
concrete class (Equinox's abstract/final pattern)."""

from __future__ import annotations

import abc
import ast
import importlib
import inspect
import json
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "sphnn"
MAX_LINES = 500
ONE_IDEA = "One idea:"


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()
PACKAGES = {m for m, p in MODULES.items() if p.name == "__init__.py"}
TREES = {m: ast.parse(p.read_text(encoding="utf-8")) for m, p in MODULES.items()}


def _targets(module: str, node: ast.ImportFrom | ast.Import) -> list[str]:
    """The sphnn modules an import statement executes (a package's ``__init__``
    only when a name is taken from it, not for ``from pkg import submodule``)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name in MODULES]
    if node.level:
        base = module.split(".") if module in PACKAGES else module.split(".")[:-1]
        base = base[: len(base) - (node.level - 1)]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    subs = [f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in MODULES]
    out = list(subs)
    if target in MODULES and (node.module is not None or len(subs) < len(node.names)):
        out.append(target)
    return out


def _imports():
    """``{module: [(target, line, local), ...]}`` over every import statement,
    module-level or inside a function."""
    graph: dict[str, list] = {}
    for module, tree in TREES.items():
        local = {id(n) for f in ast.walk(tree)
                 if isinstance(f, ast.FunctionDef | ast.AsyncFunctionDef) for n in ast.walk(f)}
        for node in ast.walk(tree):
            if isinstance(node, ast.Import | ast.ImportFrom):
                for target in _targets(module, node):
                    if target != module:
                        graph.setdefault(module, []).append(
                            (target, node.lineno, id(node) in local))
    return graph


def _cycles(graph) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    adj = {m: sorted({t for t, _, _ in graph.get(m, [])}) for m in MODULES}
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in adj[v]:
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

    for v in adj:
        if v not in index:
            visit(v)
    return out


def test_the_graph_finds_a_cycle():
    # the checker itself: a two-module cycle through a function-local import
    graph = {"sphnn.structure": [("sphnn.calculus", 1, False)],
             "sphnn.calculus": [("sphnn.structure", 9, True)]}
    assert _cycles(graph) == [["sphnn.calculus", "sphnn.structure"]]
    assert _cycles({"sphnn.structure": [("sphnn.calculus", 1, False)]}) == []


def test_no_import_cycles():
    """Function-local imports count: one that closes a cycle only hides it."""
    graph = _imports()
    cycles = _cycles(graph)
    lines = []
    for comp in cycles:
        lines.append(" ↔ ".join(comp))
        lines += [f"    {m}:{ln} imports {t}{' (inside a function)' if loc else ''}"
                  for m in comp for t, ln, loc in graph.get(m, []) if t in comp]
    assert not cycles, "import cycles:\n" + "\n".join(lines)


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def test_no_private_names_imported_across_modules():
    """No ``from .x import _helper``; a package's private modules (Diffrax's
    ``_solver/`` pattern) are imported only from inside that package."""
    bad = []
    for module, tree in TREES.items():
        own = module if module in PACKAGES else module.rpartition(".")[0]
        for node in ast.walk(tree):
            if not isinstance(node, ast.ImportFrom):
                continue
            targets = _targets(module, node)
            if not targets:
                continue
            for a in node.names:
                sub = next((t for t in targets if t.endswith("." + a.name)), None)
                if sub is None and _private(a.name):
                    bad.append(f"{module}:{node.lineno} imports the private name {a.name}")
            for target in targets:
                parts = target.split(".")
                for i, part in enumerate(parts):
                    parent = ".".join(parts[:i])
                    if _private(part) and not (own + ".").startswith(parent + "."):
                        bad.append(f"{module}:{node.lineno} imports {target}, private to "
                                   f"{parent}")
    assert not bad, "private names imported across modules:\n" + "\n".join(bad)


def test_large_modules_hold_one_idea():
    """Over ~500 lines only with a module docstring line ``One idea: …``."""
    bad = []
    for module, path in MODULES.items():
        n = path.read_text(encoding="utf-8").count("\n")
        doc = ast.get_docstring(TREES[module]) or ""
        if n > MAX_LINES and ONE_IDEA not in doc:
            bad.append(f"{module}: {n} lines and no '{ONE_IDEA}' in its docstring")
    assert not bad, "\n".join(bad)


def _abstract(cls) -> bool:
    """Abstract: named ``Abstract…``, or with abstract methods (``abc``), or an
    Equinox module with an unset ``AbstractVar``/``AbstractClassVar``."""
    return (cls.__name__.startswith("Abstract") or inspect.isabstract(cls)
            or bool(getattr(cls, "__abstractvars__", ()))
            or bool(getattr(cls, "__abstractclassvars__", ())))


def _concrete_on_concrete(classes) -> list[str]:
    """``Child <- Base`` for every concrete class with a concrete sphnn class
    anywhere among its bases (its MRO)."""
    bad = []
    for cls in classes:
        if _abstract(cls):
            continue
        for base in cls.__mro__[1:]:
            if base.__module__.split(".")[0] == "sphnn" and not _abstract(base):
                bad.append(f"{cls.__module__}.{cls.__qualname__} <- "
                           f"{base.__module__}.{base.__qualname__}")
    return bad


def test_the_final_rule_finds_a_concrete_base():
    # the checker itself, on classes posing as sphnn's
    import equinox as eqx

    class Base(eqx.Module):
        a: int = 0

    class Child(Base):
        b: int = 1

    class AbstractBase(eqx.Module):
        a: eqx.AbstractVar[int]

    class Final(AbstractBase):
        a: int = 0

    class ABase(abc.ABC):
        @abc.abstractmethod
        def f(self): ...

    class AFinal(ABase):
        def f(self):
            return 1

    for c in (Base, Child, AbstractBase, Final, ABase, AFinal):
        c.__module__ = "sphnn.fake"
    assert _concrete_on_concrete([Base, Child, AbstractBase, Final, ABase, AFinal]) == [
        "sphnn.fake.test_the_final_rule_finds_a_concrete_base.<locals>.Child <- "
        "sphnn.fake.test_the_final_rule_finds_a_concrete_base.<locals>.Base"]


def test_no_concrete_class_subclasses_a_concrete_class():
    """Shared behaviour lives in abstract bases (``AbstractPHS``,
    ``AbstractExplicitPHS``, ``AbstractScheme``, …); concrete classes are final.
    Every class defined in src/sphnn is checked (a module that needs an optional
    extra, e.g. ray, is skipped)."""
    classes = []
    for name in sorted(MODULES):
        try:
            module = importlib.import_module(name)
        except ImportError as err:
            if (err.name or "").split(".")[0] == "sphnn":
                raise
            continue
        classes += [c for c in vars(module).values()
                    if inspect.isclass(c) and c.__module__ == name]
    assert len(classes) > 100
    bad = _concrete_on_concrete(classes)
    assert not bad, "concrete classes subclassing concrete classes:\n" + "\n".join(bad)


_IMPORT_EACH = """
import importlib, json, sys, time
names = json.loads(sys.argv[1])
failed = {}
for name in names:
    for key in [k for k in sys.modules if k == "sphnn" or k.startswith("sphnn.")]:
        del sys.modules[key]
    try:
        importlib.import_module(name)
    except Exception as err:  # noqa: BLE001
        failed[name] = f"{type(err).__name__}: {err}"
print(json.dumps(failed))
"""


@pytest.mark.slow
def test_every_module_imports_alone():
    """Each module imported first, in a clean ``sphnn`` namespace: an order
    dependence (a cycle that works only from one entry point) fails here.
    About 0.5 s per module (each re-imports the package), so a slow test; the
    static checks above run in every suite."""
    names = sorted(MODULES)
    out = subprocess.run([sys.executable, "-c", _IMPORT_EACH, json.dumps(names)],
                         capture_output=True, text=True, timeout=900, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    failed = json.loads(out.stdout.strip().splitlines()[-1])
    assert not failed, "\n".join(f"{k}: {v}" for k, v in failed.items())
