"""Rebuild docs/experiments.md (and docs/figures/experiments/) from a `sphnn reproduce` output.

    sphnn reproduce all --quick --out runs
    python docs/scripts/experiments_doc.py runs quick
"""

import json
import shutil
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1]
VERDICT = {True: "held", False: "**did not hold**", None: "not decided"}


def main(root: str, profile: str) -> None:
    root = Path(root)
    figures = DOCS / "figures" / "experiments"
    lines = [
        "# The paper's experiments",
        "",
        "`sphnn reproduce NAME|all [--quick] [--out DIR]` runs each experiment of docs/experiments.md and",
        "writes `DIR/NAME/{config.json, metrics.json, figures/*.png, report.md}` and one",
        "`DIR/index.html`. Each experiment records the paper's claim beside our measurement;",
        "where they disagree the report says so. Profile below: "
        f"**{profile}** (2 CPU cores, float64). Rebuild this page with "
        "`python docs/scripts/experiments_doc.py DIR PROFILE`.",
        "",
        "## Claims vs measurements",
        "",
        "| experiment | claim | paper | measured | verdict |",
        "|---|---|---|---|---|",
    ]
    sections = []
    for folder in sorted(p for p in root.iterdir() if (p / "metrics.json").exists()):
        metrics = json.loads((folder / "metrics.json").read_text())
        for c in metrics["claims"]:
            note = f" ({c['note']})" if c.get("note") else ""
            lines.append(f"| {folder.name} | {c['claim']} | {c['paper']} | {c['measured']} | "
                         f"{VERDICT[c['holds']]}{note} |")
        target = figures / folder.name
        if target.exists():
            shutil.rmtree(target)
        target.mkdir(parents=True)
        pngs = sorted((folder / "figures").glob("*.png"))
        for f in pngs:
            shutil.copy(f, target / f.name)
        sections += ["", f"## {folder.name}", "",
                     f"Wall time {metrics.get('wall_time_s', float('nan')):.0f} s.", ""]
        sections += [f"![{f.stem}](figures/experiments/{folder.name}/{f.name})" for f in pngs]
    (DOCS / "experiments.md").write_text("\n".join(lines + sections) + "\n")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else "quick")
