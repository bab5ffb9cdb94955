"""The HTML report renderer shared by ``sphnn reproduce``, ``sphnn demo`` and
``sphnn train``: metrics as formatted tables (numbers to 4 significant digits,
matrices row by row, never a raw JSON list), figures beside them, relative links
only (the page opens from disk without a server)."""

from __future__ import annotations

import html
import itertools
from collections.abc import Iterable

STYLE = """body{font-family:sans-serif;max-width:1200px;margin:auto;padding:1em}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:3px 8px}
.ok{background:#dfd}.bad{background:#fdd}.na{background:#eee}
.figs{display:flex;flex-wrap:wrap;gap:8px}figure{margin:0}img{max-width:380px}"""


def flatten(d: dict, prefix: str = "") -> dict:
    """Nested metrics as ``{"a.b": value}``; lists longer than 6 (series, samples)
    are left out of the table (they belong in a figure)."""
    flat = {}
    for k, v in d.items():
        if isinstance(v, dict):
            flat.update(flatten(v, f"{prefix}{k}."))
        elif not isinstance(v, list) or len(v) <= 6:
            flat[f"{prefix}{k}"] = v
    return flat


def format_value(v) -> str:
    """A metric as text: numbers to 4 significant digits, a list as its
    formatted entries (a matrix row by row), never a raw JSON list."""
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list | tuple):
        if v and all(isinstance(r, list | tuple) for r in v):
            return "; ".join("(" + ", ".join(format_value(x) for x in r) + ")" for r in v)
        return ", ".join(format_value(x) for x in v)
    return str(v)


def table(rows: Iterable[Iterable[str]], header: Iterable[str] | None = None,
          classes: Iterable[str | None] | None = None) -> str:
    """An HTML table of text cells (escaped); ``classes`` styles the last cell
    of each row (``ok``, ``bad``, ``na``)."""
    head = "" if header is None else "<tr>" + "".join(
        f"<th>{html.escape(h)}</th>" for h in header) + "</tr>"
    body = []
    styles = itertools.repeat(None) if classes is None else classes
    for row, cls in zip(rows, styles, strict=False):  # repeat(None) has no length
        cells = [html.escape(str(c)) for c in row]
        last = cells.pop() if cells else ""
        attr = f" class='{cls}'" if cls else ""
        body.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells)
                    + f"<td{attr}>{last}</td></tr>")
    return f"<table>{head}{''.join(body)}</table>"


def metrics_table(metrics: dict) -> str:
    """The metrics (nested dicts flattened) as a two-column formatted table."""
    return table((k, format_value(v)) for k, v in flatten(metrics).items())


def figures(paths: Iterable[str]) -> str:
    """Figures by relative path, captioned by file name."""
    items = []
    for path in paths:
        stem = path.rsplit("/", 1)[-1].rsplit(".", 1)[0]
        items.append(f"<figure><img src='{path}' alt='{stem}'>"
                     f"<figcaption>{html.escape(stem.replace('_', ' '))}</figcaption></figure>")
    return f"<div class='figs'>{''.join(items)}</div>"


def page(title: str, heading: str, body: str) -> str:
    """A complete page around ``body`` (already HTML)."""
    title, heading = html.escape(title, quote=False), html.escape(heading, quote=False)
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{title}</title>\n"
            f"<style>{STYLE}</style>\n</head><body><h1>{heading}</h1>{body}</body></html>")


__all__ = ["figures", "flatten", "format_value", "metrics_table", "page", "table"]
