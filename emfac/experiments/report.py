"""Writing an experiment's outputs atomically: PNG figures, CSV tables, a Markdown summary."""

from __future__ import annotations

import csv
import io
from pathlib import Path

from perimeter_defense.render import save_figure

from emfac.run_files import atomic_write


def write_csv(path: Path, rows: list[dict]) -> None:
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    w.writerows(rows)
    atomic_write(Path(path), buf.getvalue())


def write_markdown(path: Path, text: str) -> None:
    atomic_write(Path(path), text.rstrip() + "\n")


def markdown_table(rows: list[dict], columns: list[str] | None = None, fmt="{:.3g}") -> str:
    if not rows:
        return "(no rows)\n"
    columns = columns or list(rows[0])

    def cell(v):
        return fmt.format(v) if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(r.get(c, "")) for c in columns) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_png(fig, path: Path) -> None:
    """Write the figure atomically (the renderer's writer), then free it."""
    save_figure(fig, str(path))
    pyplot().close(fig)
