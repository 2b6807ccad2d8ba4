"""Writing results: everything is rendered in memory first, then each file is written atomically.

``Bundle`` collects the files of one experiment (JSON, CSV, Markdown, PNG); ``commit`` writes
each to a temporary file beside its target and renames it into place (``os.replace``), JSON
through ``shared.jsonio.write_json_atomic``. An interrupted run therefore leaves every file either
as it was or complete - never half written - and since rendering happens before any write, a
Ctrl-C during the (long) simulation phase leaves the output directory untouched.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless; must precede pyplot

import matplotlib.pyplot as plt  # noqa: E402

from shared.jsonio import json_safe as clean_json  # noqa: E402  (also used by the eval modules)
from shared.jsonio import write_bytes_atomic, write_json_atomic  # noqa: E402


#: Figure resolution: keeps the committed PNGs small (each well under 300 KB).
DPI = 100


def csv_text(rows: list[dict[str, Any]], fieldnames: list[str] | None = None) -> str:
    fieldnames = fieldnames or (list(rows[0]) if rows else [])
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fieldnames, lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: _csv_value(row.get(k)) for k in fieldnames})
    return buf.getvalue()


def _csv_value(v: Any) -> Any:
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(round(v, 6))
    return v


def figure_png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


@dataclass
class Bundle:
    """The files of one experiment: name -> content, written by ``commit``."""

    json: dict[str, Any] = field(default_factory=dict)  # relative path -> object
    text: dict[str, str] = field(default_factory=dict)  # relative path -> text (CSV, Markdown)
    png: dict[str, bytes] = field(default_factory=dict)  # relative path -> PNG bytes

    def merge(self, other: "Bundle") -> "Bundle":
        self.json.update(other.json)
        self.text.update(other.text)
        self.png.update(other.png)
        return self

    def commit(self, out_dir: str | Path, figure_dir: str | Path | None = None) -> list[Path]:
        """Write everything (PNGs into ``figure_dir`` if given); returns the paths written."""
        out_dir = Path(out_dir)
        fig_dir = Path(figure_dir) if figure_dir is not None else out_dir
        written = []
        for name, data in self.png.items():
            written.append(write_bytes_atomic(fig_dir / name, data))
        for name, text in self.text.items():
            written.append(write_bytes_atomic(out_dir / name, text.encode()))
        for name, obj in self.json.items():
            written.append(write_json_atomic(out_dir / name, clean_json(obj)))
        return written


def fmt(value: Any, digits: int = 3) -> str:
    """A number for a Markdown cell ('' for None/NaN)."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int,)) and not isinstance(value, bool):
        return str(value)
    try:
        v = float(value)
    except (TypeError, ValueError):
        return str(value)
    if math.isnan(v):
        return ""
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return f"{v:.{digits}f}"


def md_table(header: list[str], rows: list[list[Any]], align: list[str] | None = None) -> str:
    align = align or ["---"] * len(header)
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(align) + "|"]
    for row in rows:
        lines.append("| " + " | ".join(str(c) for c in row) + " |")
    return "\n".join(lines) + "\n"
