"""The sweep's table: rows in a deterministic order, ``runs.csv`` and ``runs.json``."""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from trajopt.studies.tasks import COLUMNS, Task
from trajopt.util.io import jsonable, write_json_atomic, write_text_atomic

__all__ = ["assemble", "sort_key", "to_csv", "write_table"]


def sort_key(row: dict[str, Any]) -> tuple[Any, ...]:
    """Deterministic order of the rows of ``runs.csv``."""
    return (
        row["study"],
        row["variant"],
        row["method"],
        row["objective_name"],
        row["n_mbs"],
        row["T"],
        row["seed"],
    )


def assemble(
    keyed: Iterable[tuple[Task, str]], results: dict[str, dict[str, Any]]
) -> list[dict[str, Any]]:
    """One row per task: its labels, its key and its computation's columns, sorted."""
    rows = []
    for task, k in keyed:
        r = results.get(k, {"status": "error", "ok": False, "error": "no result"})
        row = {c: None for c in COLUMNS}
        row.update({c: r.get(c) for c in COLUMNS if c in r})
        row.update(task.labels)
        row["key"] = k
        row["error"] = row["error"] or ""
        row["waypoints"] = r.get("waypoints")
        rows.append(row)
    rows.sort(key=sort_key)
    return rows


def to_csv(rows: Iterable[dict[str, Any]]) -> str:
    """The rows as CSV text with the :data:`COLUMNS` (None as an empty cell)."""
    buf = io.StringIO()
    writer = csv.DictWriter(
        buf, fieldnames=list(COLUMNS), extrasaction="ignore", lineterminator="\n"
    )
    writer.writeheader()
    for r in rows:
        writer.writerow({c: ("" if r.get(c) is None else r.get(c)) for c in COLUMNS})
    return buf.getvalue()


def write_table(rows: list[dict[str, Any]], out: Path, meta: dict[str, Any]) -> list[Path]:
    """Write ``runs.csv`` and its mirror ``runs.json`` (no waypoints) atomically."""
    paths = [out / "runs.csv", out / "runs.json"]
    write_text_atomic(paths[0], to_csv(rows))
    write_json_atomic(
        paths[1],
        jsonable(
            {**meta, "columns": list(COLUMNS), "rows": [{c: r[c] for c in COLUMNS} for r in rows]}
        ),
    )
    return paths
