"""The field's results, from the plants' folders: ``plants.csv`` (a row per plant of the manifest, in its order),
``plots.csv`` (per plot: plants counted, total, mean and sample standard deviation of the counts) and
``field.png`` (the counts per plot, each plant a point with its interval). Each file is written in one step."""

from __future__ import annotations

import csv
import io
import statistics
from pathlib import Path

from cropnerf_ns.batch.manifest import Plant
from cropnerf_ns.batch.plant import failure, finished
from cropnerf_ns.outputs.atomic import atomic_path, write_text_atomic

PLANTS_FILE = "plants.csv"
PLOTS_FILE = "plots.csv"
PICTURE_FILE = "field.png"
PLANT_COLUMNS = ("plant", "plot", "genotype", "date", "status", "count", "count_lo", "count_hi", "interval_level",
                 "warnings", "error", "run_folder", "count_folder")
PLOT_COLUMNS = ("plot", "plants", "total", "mean", "sd", "not_counted")
NO_PLOT = "(no plot)"
"""The plot label of plants whose row has none (tables and picture)."""


def plant_rows(field: Path, plants: list[Plant], settings: dict) -> list[dict[str, str]]:
    """A row per plant: ``status`` done (with its count), failed (with the error line) or pending."""
    rows = []
    for plant in plants:
        row = dict.fromkeys(PLANT_COLUMNS, "")
        row.update(plant=plant.plant_id, plot=plant.plot, genotype=plant.genotype, date=plant.date, status="pending")
        record, failed = finished(field, plant, settings), failure(field, plant)
        if record is not None:
            interval = record.get("count_interval") or ("", "")
            row.update(
                status="done", count=str(record["count"]), count_lo=str(interval[0]), count_hi=str(interval[1]),
                interval_level=str(record.get("interval_level") or ""), warnings=" | ".join(record["warnings"]),
                run_folder=_relative(record["run_folder"], field), count_folder=_relative(record["count_folder"], field),
            )
        elif failed is not None:
            row.update(status="failed", error=f"{failed.get('stage', '')}: {failed.get('error', '')}")
        rows.append(row)
    return rows


def plot_rows(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    """Per plot (in the order plots first appear): counted plants, total, mean, sd (n - 1; empty under 2 plants)
    and the plants not counted (failed or pending)."""
    plots: dict[str, list[dict[str, str]]] = {}
    for row in rows:
        plots.setdefault(row["plot"] or NO_PLOT, []).append(row)
    table = []
    for plot, members in plots.items():
        counts = [int(row["count"]) for row in members if row["status"] == "done"]
        table.append({
            "plot": plot, "plants": str(len(counts)), "total": str(sum(counts)),
            "mean": f"{statistics.mean(counts):.2f}" if counts else "",
            "sd": f"{statistics.stdev(counts):.2f}" if len(counts) > 1 else "",
            "not_counted": str(len(members) - len(counts)),
        })
    return table


def write_field(field: Path, plants: list[Plant], settings: dict) -> list[dict[str, str]]:
    """Write ``plants.csv``, ``plots.csv`` and ``field.png`` into ``field``; returns the plant rows."""
    field = Path(field)
    rows = plant_rows(field, plants, settings)
    plots = plot_rows(rows)
    write_text_atomic(field / PLANTS_FILE, _csv_text(PLANT_COLUMNS, rows))
    write_text_atomic(field / PLOTS_FILE, _csv_text(PLOT_COLUMNS, plots))
    with atomic_path(field / PICTURE_FILE) as tmp:
        _draw(tmp, rows, [plot["plot"] for plot in plots])
    return rows


def _relative(folder: str, field: Path) -> str:
    """``folder`` relative to the field's folder when inside it (the tables then move with the folder)."""
    if not folder:
        return ""
    path, base = Path(folder), Path(field).absolute()
    return str(path.relative_to(base)) if path.is_relative_to(base) else folder


def _csv_text(columns: tuple[str, ...], rows: list[dict[str, str]]) -> str:
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return text.getvalue()


def _draw(path: Path, rows: list[dict[str, str]], plots: list[str]) -> None:
    """Counts per plot: each counted plant a point with its interval, spread across the plot's column, and the
    plot's mean as a bar."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(max(5.0, 1.2 * len(plots) + 2), 4), dpi=100)
    counted = 0
    for x, plot in enumerate(plots):
        members = [row for row in rows if (row["plot"] or NO_PLOT) == plot and row["status"] == "done"]
        counted += len(members)
        for k, row in enumerate(members):
            offset = 0.0 if len(members) == 1 else -0.25 + 0.5 * k / (len(members) - 1)
            count = int(row["count"])
            if row["count_lo"]:
                lo, hi = int(row["count_lo"]), int(row["count_hi"])
                axes.vlines(x + offset, lo, hi, colors="0.6", linewidth=1)
            axes.plot(x + offset, count, "o", color="tab:green", markersize=5)
        if members:
            mean = statistics.mean(int(row["count"]) for row in members)
            axes.hlines(mean, x - 0.35, x + 0.35, colors="black", linewidth=2)
    axes.set_xticks(range(len(plots)), plots, rotation=30 if len(plots) > 6 else 0)
    axes.set_xlim(-0.6, len(plots) - 0.4)
    axes.set_ylim(bottom=0)
    axes.set_xlabel("plot")
    axes.set_ylabel("crops per plant")
    levels = sorted({row["interval_level"] for row in rows if row["interval_level"]})
    line = f"; line: {float(levels[0]) * 100:.0f} % interval" if len(levels) == 1 else ""
    axes.set_title(f"{counted} of {len(rows)} plants counted (bar: plot mean{line})", fontsize=10)
    axes.grid(axis="y", alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, format="png", metadata={"Software": None})
    plt.close(figure)
