"""The HTML report of a ``sphnn train`` folder.

``report.html`` holds the test metrics as formatted tables (the summary the
command prints, then every metric), the loss curve ``loss.png`` (training and
validation loss against the optimiser step) and the run's configuration. It is
rendered by `sphnn.htmlreport`, the renderer of the experiments' reports, and
written inside the run's staged output folder, so ``--force`` governs it as it
governs the rest of the folder.
"""

from __future__ import annotations

import html
from pathlib import Path

from ..htmlreport import figures, metrics_table, page, table

REPORT = "report.html"
LOSS_FIGURE = "loss.png"


def write_report(out: Path, *, run: dict, metrics: dict, history: dict,
                 summary: list[tuple[str, str]]) -> Path:
    """Write ``out/loss.png`` and ``out/report.html``; returns the page's path.

    ``run``: the configuration ``sphnn train`` saved; ``history``: the
    [`sphnn.nn.fit`][sphnn.nn.fit] history (``step``, ``train_loss``,
    ``val_loss``); ``summary``: ``(name, value)`` rows of the headline metrics."""
    from ..plots import training_curves

    out = Path(out)
    training_curves(history, out / LOSS_FIGURE, labels=str(run.get("model", "model")),
                    title=f"{run.get('model')}: {run.get('loss_name', run.get('loss'))}")
    notes = "".join(f"<li>{html.escape(str(n), quote=False)}</li>"
                    for n in run.get("notes") or [])
    config = {k: v for k, v in run.items() if k != "notes"}
    body = ("<h2>Test metrics</h2>" + table(summary, header=("metric", "value"))
            + "<h2>Loss</h2>" + figures([LOSS_FIGURE])
            + (f"<h2>Notes</h2><ul>{notes}</ul>" if notes else "")
            + "<h2>All metrics</h2>" + metrics_table(metrics)
            + "<h2>Configuration</h2>" + metrics_table(config)
            + "<p><a href='metrics.json'>metrics.json</a> · <a href='config.json'>config.json"
            "</a> · <a href='history.json'>history.json</a></p>")
    path = out / REPORT
    path.write_text(page("sphnn train report", f"sphnn train: {run.get('model')} "
                         f"({run.get('loss_name', run.get('loss'))})", body))
    return path


__all__ = ["LOSS_FIGURE", "REPORT", "write_report"]
