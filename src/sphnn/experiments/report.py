"""Writes each experiment's ``config.json``, ``metrics.json``, ``report.md`` and one
``index.html`` over every experiment in an output folder (relative links only,
so it opens from disk without a server; the HTML by `sphnn.htmlreport`)."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from ..htmlreport import figures, flatten, format_value, metrics_table, page, table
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
    for k, v in flatten(result.metrics).items():
        lines.append(f"| {k} | {format_value(v)} |")
    lines += ["", "## Figures", ""]
    lines += [f"![{Path(f).stem}]({f})" for f in result.figures]
    lines += ["", "## Configuration", "", "```json",
              json.dumps(result.config, indent=2, default=_json), "```", ""]
    (out / "report.md").write_text("\n".join(lines))


def write_index(root: Path) -> Path:
    """``root/index.html`` over every experiment folder in ``root`` that has a report."""
    sections = []
    for folder in sorted(p for p in root.iterdir() if (p / "metrics.json").exists()):
        metrics = json.loads((folder / "metrics.json").read_text())
        claims = metrics.pop("claims", [])
        claims_html = table(
            ((c["claim"], c["paper"], c["measured"], VERDICT[c["holds"]]) for c in claims),
            header=("claim", "paper", "measured", "verdict"),
            classes=[{True: "ok", False: "bad", None: "na"}[c["holds"]] for c in claims])
        figs = figures(f"{folder.name}/figures/{f.name}"
                       for f in sorted((folder / "figures").glob("*.png")))
        sections.append(
            f"<section id='{folder.name}'><h2>{folder.name}</h2>"
            f"<p><a href='{folder.name}/report.md'>report.md</a> · "
            f"<a href='{folder.name}/metrics.json'>metrics.json</a> · "
            f"<a href='{folder.name}/config.json'>config.json</a></p>"
            f"<h3>Claims</h3>{claims_html}"
            f"<h3>Metrics</h3>{metrics_table(metrics)}{figs}</section>"
        )
    nav = " · ".join(f"<a href='#{s.split(chr(39))[1]}'>{s.split(chr(39))[1]}</a>"
                     for s in sections)
    path = root / "index.html"
    path.write_text(page("sphnn experiments", "sphnn: the paper's experiments",
                         f"<p>{nav}</p>{''.join(sections)}"))
    return path
