"""Writes each experiment's ``config.json``, ``metrics.json``, ``report.md`` and one
``index.html`` over every experiment in an output folder (relative links only,
so it opens from disk without a server)."""

from __future__ import annotations

import html
import json
from dataclasses import asdict
from pathlib import Path

from .base import Result

VERDICT = {True: "held", False: "did NOT hold", None: "not decided"}


def _json(obj):
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot serialise {type(obj).__name__}")


def write_experiment(name: str, out: Path, result: Result) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(result.config, indent=2, default=_json))
    metrics = {**result.metrics, "claims": [asdict(c) for c in result.claims]}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, default=_json))
    lines = [f"# Experiment `{name}`", "", result.summary, "", "## The paper's claims", "",
             "| claim | paper | measured | verdict |", "|---|---|---|---|"]
    for c in result.claims:
        verdict = VERDICT[c.holds] + (f" ({c.note})" if c.note else "")
        lines.append(f"| {c.claim} | {c.paper} | {c.measured} | {verdict} |")
    contradicted = [c for c in result.claims if c.holds is False]
    if contradicted:
        lines += ["", "**Where our measurement contradicts the paper:** "
                  + "; ".join(f"{c.claim}: paper says {c.paper}, we measured {c.measured}"
                              for c in contradicted) + "."]
    lines += ["", "## Metrics", "", "| metric | value |", "|---|---|"]
    for k, v in _flat(result.metrics).items():
        lines.append(f"| {k} | {_fmt(v)} |")
    lines += ["", "## Figures", ""]
    lines += [f"![{Path(f).stem}]({f})" for f in result.figures]
    lines += ["", "## Configuration", "", "```json",
              json.dumps(result.config, indent=2, default=_json), "```", ""]
    (out / "report.md").write_text("\n".join(lines))


def _flat(d: dict, prefix: str = "") -> dict:
    flat = {}
    for k, v in d.items():
        if isinstance(v, dict):
            flat.update(_flat(v, f"{prefix}{k}."))
        elif not isinstance(v, list) or len(v) <= 6:
            flat[f"{prefix}{k}"] = v
    return flat


def _fmt(v) -> str:
    """A metric as text: numbers to 4 significant digits, a list as its
    formatted entries (a matrix row by row), never a raw JSON list."""
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list | tuple):
        if v and all(isinstance(r, list | tuple) for r in v):
            return "; ".join("(" + ", ".join(_fmt(x) for x in r) + ")" for r in v)
        return ", ".join(_fmt(x) for x in v)
    return str(v)


def write_index(root: Path) -> Path:
    """``root/index.html`` over every experiment folder in ``root`` that has a report."""
    sections = []
    for folder in sorted(p for p in root.iterdir() if (p / "metrics.json").exists()):
        metrics = json.loads((folder / "metrics.json").read_text())
        claims = metrics.pop("claims", [])
        rows = "".join(
            f"<tr><td>{html.escape(c['claim'])}</td><td>{html.escape(c['paper'])}</td>"
            f"<td>{html.escape(c['measured'])}</td>"
            f"<td class='{ {True: 'ok', False: 'bad', None: 'na'}[c['holds']] }'>"
            f"{VERDICT[c['holds']]}</td></tr>"
            for c in claims
        )
        mrows = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(_fmt(v))}</td></tr>"
                        for k, v in _flat(metrics).items())
        figs = "".join(
            f"<figure><img src='{folder.name}/figures/{f.name}' alt='{f.stem}'>"
            f"<figcaption>{html.escape(f.stem.replace('_', ' '))}</figcaption></figure>"
            for f in sorted((folder / "figures").glob("*.png"))
        )
        sections.append(
            f"<section id='{folder.name}'><h2>{folder.name}</h2>"
            f"<p><a href='{folder.name}/report.md'>report.md</a> · "
            f"<a href='{folder.name}/metrics.json'>metrics.json</a> · "
            f"<a href='{folder.name}/config.json'>config.json</a></p>"
            f"<h3>Claims</h3><table><tr><th>claim</th><th>paper</th><th>measured</th>"
            f"<th>verdict</th></tr>{rows}</table>"
            f"<h3>Metrics</h3><table>{mrows}</table><div class='figs'>{figs}</div></section>"
        )
    nav = " · ".join(f"<a href='#{s.split(chr(39))[1]}'>{s.split(chr(39))[1]}</a>"
                     for s in sections)
    page = f"""<!doctype html><html><head><meta charset='utf-8'><title>sphnn experiments</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:auto;padding:1em}}
table{{border-collapse:collapse;margin:.5em 0}}td,th{{border:1px solid #ccc;padding:3px 8px}}
.ok{{background:#dfd}}.bad{{background:#fdd}}.na{{background:#eee}}
.figs{{display:flex;flex-wrap:wrap;gap:8px}}figure{{margin:0}}img{{max-width:380px}}</style>
</head><body><h1>sphnn: the paper's experiments</h1><p>{nav}</p>{''.join(sections)}</body></html>"""
    path = root / "index.html"
    path.write_text(page)
    return path
