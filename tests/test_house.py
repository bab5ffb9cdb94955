"""The house rules that a reviewer would otherwise check by eye (issue 16).

- the documentation site builds with ``mkdocs build --strict`` (a broken
  cross-reference or an unreadable docstring fails), and its equation table
  covers every numbered equation of the paper;
- the docstrings use what mkdocstrings renders: no Sphinx roles, equations cited
  by number (no LaTeX labels), no reference to files outside the repository
  (``python docs/scripts/fix_docstrings.py FILE`` rewrites roles and labels);
- the examples of the tour of the paper compile (they run under ``-m slow``);
- the static type check of src/ reports no error (basedpyright, basic mode);
- ``sphnn.__version__`` is the installed distribution's;
- no variable of src/ is named ``sys`` (a system is ``system``);
- the run-time shape/type and rank-promotion checks are on in this module.
"""

from __future__ import annotations

import ast
import importlib.metadata
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "sphnn"
DOCS = ROOT / "docs"
N_EQUATIONS = 54  # numbered equations of arXiv:2509.06674 as compiled


def _bin(name: str) -> str:
    here = Path(sys.executable).parent / name
    return str(here) if here.exists() else (shutil.which(name) or name)


def _sources():
    return sorted(SRC.rglob("*.py"))


def test_docs_site_builds_strictly(tmp_path):
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    run = subprocess.run([_bin("mkdocs"), "build", "--strict", "--quiet", "-d", str(tmp_path)],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    log = run.stdout + run.stderr
    assert run.returncode == 0, log[-4000:]
    assert "WARNING" not in log, log[-4000:]
    for page in ("index.html", "paper_tour/index.html", "equations/index.html",
                 "conventions/index.html", "api/sphnn/index.html",
                 "api/sphnn.nn/index.html", "benchmarks/index.html", "experiments/index.html"):
        assert (tmp_path / page).is_file(), page
    api = (tmp_path / "api" / "sphnn" / "index.html").read_text()
    assert 'id="sphnn.PHS"' in api and 'id="sphnn.check_passivity"' in api  # from docstrings
    assert 'id="sphnn.solve.solve"' in (tmp_path / "api" / "sphnn.solve" / "index.html").read_text()


def test_equation_table_covers_every_numbered_equation():
    table = (DOCS / "equations.md").read_text().split("Statements without")[0]
    cited = set()
    for row in re.findall(r"^\| ([^|]+) \|", table, flags=re.M):
        for a, b in re.findall(r"\((\d+)\)(?:–\((\d+)\))?", row):
            cited.update(range(int(a), int(b or a) + 1))
    assert cited == set(range(1, N_EQUATIONS + 1)), sorted(set(range(1, N_EQUATIONS + 1)) - cited)


ROLE = re.compile(r":(?:func|class|meth|mod|data|attr|obj|exc|math|ref):`")
LABEL = re.compile(r"``?(?:eq|def|prop|thm|lem|sec):[\w-]+``?"
                   # bare, e.g. "Definition def:dsphs" (``tab:`` is matplotlib's, not a label)
                   r"|\b(?:eq|def|prop|thm|lem|sec|subsec|fig|cor|rem|app):[A-Za-z][\w-]*"
                   r"|\\(?:label|ref|eqref|autoref|cref)\{"
                   r"|(?:Definition|Proposition|Theorem|Remark)\s+(?:prop\d+|sec\d+\w*|dsphs|lcsphs"
                   r"|adcond|eisosd|mio|nonmio|conv)\b"
                   r"|(?:eqs?\.|Definition|Proposition|Theorem)\s+``?[A-Za-z][\w:]*``?"
                   r"|\beqs?\. (?:adcond|passivity_inequality|pathwise_energy|lcsphs|calc|wp|sp)\b"
                   r"|\beqs?\. (?:eq|def|prop):\w+")


def test_the_label_pattern_catches_every_form():
    for label in ("Definition def:dsphs", "eq:phs_drift", "``prop:51``", "Proposition prop41",
                  r"see \eqref{lcsphs}", r"\label{mat}", "eq. ``mat``", "eqs. adcond"):
        assert LABEL.search(label), label
    for text in ("Definition 8", "eq. (49)", 'color="tab:blue"', "Proposition 3", "def f(x):"):
        assert not LABEL.search(text), text


@pytest.mark.parametrize("where", ["src", "docs"])
def test_docstrings_render_and_stand_alone(where):
    files = (_sources() if where == "src"
             else sorted(DOCS.glob("*.md")) + [ROOT / "README.md"])
    bad = []
    for path in files:
        text = path.read_text()
        for pattern, why in ((ROLE, "Sphinx role"), (LABEL, "LaTeX label instead of a number"),
                             (re.compile(r"\bSPEC\b|\.\./shared"), "file outside the repository")):
            for m in pattern.finditer(text):
                line = text.count("\n", 0, m.start()) + 1
                bad.append(f"{path.relative_to(ROOT)}:{line}: {why}: {m.group(0)!r}")
    assert not bad, "\n".join(bad[:40]) + (f"\n… {len(bad)} in all" if len(bad) > 40 else "")


def _python_blocks(page: Path):
    return re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)


@pytest.mark.parametrize("page", ["index.md", "paper_tour.md"])
def test_examples_compile(page):
    blocks = _python_blocks(DOCS / page)
    assert blocks
    for code in blocks:
        compile(code, page, "exec")


@pytest.mark.slow
@pytest.mark.unchecked
@pytest.mark.parametrize("page", ["index.md", "paper_tour.md"])
def test_examples_run(page):
    namespace: dict = {"__name__": "docs"}
    for code in _python_blocks(DOCS / page):
        exec(compile(code, page, "exec"), namespace)  # noqa: S102


def test_static_types_of_src():
    run = subprocess.run([_bin("basedpyright")], cwd=ROOT, capture_output=True, text=True,
                         timeout=900)
    # The errors first: the warnings (hundreds) would push them out of a truncated log.
    errors = [line for line in run.stdout.splitlines() if " - error:" in line]
    report = "\n".join(errors) + "\n" + run.stdout[-2000:] + run.stderr[-2000:]
    assert run.returncode == 0, report
    assert re.search(r"\b0 errors\b", run.stdout), report


def test_version_is_the_distributions():
    import sphnn

    assert sphnn.__version__ == importlib.metadata.version("sphnn")


def test_no_variable_named_sys():
    found = []
    for path in _sources():
        tree = ast.parse(path.read_text())
        module_sys = any(isinstance(n, ast.Import) and any(a.name == "sys" for a in n.names)
                         for n in ast.walk(tree))
        for node in ast.walk(tree):
            if isinstance(node, ast.arg) and node.arg == "sys":
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}: parameter")
            elif isinstance(node, ast.Name) and node.id == "sys" and (
                    isinstance(node.ctx, ast.Store) or not module_sys):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}: variable")
            elif isinstance(node, ast.Attribute) and node.attr == "sys":
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}: attribute")
            elif isinstance(node, ast.keyword) and node.arg == "sys":
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}: keyword")
    assert not found, "\n".join(found[:40]) + f"\n{len(found)} in all"


def test_runtime_checks_are_on_here():
    """The checks of conftest are on (in every module): a wrong shape reaching an
    annotated function of sphnn, and an implicit rank promotion, are errors."""
    import jax.numpy as jnp
    import jaxtyping

    import sphnn

    if os.environ.get("SPHNN_TYPECHECK", "1") == "0":
        pytest.skip("run-time checks switched off")
    rotation = sphnn.systems.stochastic_rotation()
    assert sphnn.calculus.coisotropy_residual(rotation, jnp.ones(2)).shape == (1,)
    with pytest.raises(jaxtyping.TypeCheckError):
        sphnn.calculus.coisotropy_residual(rotation, jnp.ones((2, 2)))
    with pytest.raises(ValueError, match="rank_promotion"):
        jnp.ones(2) + jnp.ones((3, 2))
