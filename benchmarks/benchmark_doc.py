"""What every benchmark script shares: writing its own section of
``docs/benchmarks.md``, and naming the CPU it ran on."""

from __future__ import annotations

import platform
from pathlib import Path

DOC = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"
DOC_INTRO = "Measured performance of sphnn against hand-written loops and peer libraries.\n"


def write_section(heading: str, section: str, doc: Path = DOC) -> None:
    """Replace the section that starts with the line ``heading`` (up to the next ``## ``),
    or append it; the other scripts' sections are left as they are."""
    text = doc.read_text() if doc.exists() else "# Benchmarks\n\n" + DOC_INTRO
    lines = text.splitlines(keepends=True)
    start = next((i for i, ln in enumerate(lines) if ln.strip() == heading), None)
    if start is None:
        new = text.rstrip("\n") + "\n\n" + section.rstrip("\n") + "\n"
    else:
        end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")),
                   len(lines))
        tail = "".join(lines[end:])
        new = "".join(lines[:start]) + section.rstrip("\n") + "\n" + ("\n" + tail if tail else "")
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text(new)


def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what ``platform`` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()

