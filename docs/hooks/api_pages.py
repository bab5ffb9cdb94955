"""MkDocs hook: one API reference page per public module of sphnn.

The pages are generated at build time from the source tree (a module whose
name, or whose package's name, starts with ``_`` is private and documented
where it is re-exported), so a new public module gets its page and a
`mkdocs build --strict` checks its docstrings without anyone editing the nav.
"""

from __future__ import annotations

from pathlib import Path

from mkdocs.structure.files import File

SRC = Path(__file__).resolve().parents[2] / "src"
PACKAGE = "sphnn"
NAV_TITLE = "API reference"


def public_modules(src: Path = SRC, package: str = PACKAGE) -> list[str]:
    """Dotted names of the public modules and packages under ``src/package``, sorted."""
    names = []
    for path in sorted((src / package).rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if any(p.startswith("_") for p in parts):
            continue
        names.append(".".join(parts))
    return sorted(set(names))


def _page(name: str) -> str:
    return f"api/{name}.md"


def _nav(modules: list[str]) -> list:
    """Top-level modules in order; a package is a section: its page, then its modules."""
    nav: list = []
    packages = {m for m in modules if any(o.startswith(m + ".") for o in modules)}
    for name in modules:
        parent = name.rsplit(".", 1)[0] if "." in name else None
        if parent is not None and parent != PACKAGE:
            continue  # listed inside its package's section
        if name in packages and name != PACKAGE:
            children = [m for m in modules if m.rsplit(".", 1)[0] == name]
            nav.append({name: [{name: _page(name)}] + [{c: _page(c)} for c in children]})
        else:
            nav.append({name: _page(name)})
    return nav


def on_config(config):
    modules = public_modules()
    config["extra"]["api_modules"] = modules
    for entry in config["nav"]:
        if isinstance(entry, dict) and NAV_TITLE in entry:
            entry[NAV_TITLE] = _nav(modules)
    return config


def on_files(files, config):
    for name in config["extra"]["api_modules"]:
        content = f"# `{name}`\n\n::: {name}\n    options:\n      show_root_heading: false\n"
        files.append(File.generated(config, _page(name), content=content))
    return files
