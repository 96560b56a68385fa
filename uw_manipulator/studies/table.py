"""The results table: ``runs.parquet`` and ``runs.csv``, one row per (sample, controller).

Rows are kept sorted by ``run_id`` (sample-major, controllers in spec order), so the same spec
and seed give the same table whatever order the runs finished in.  The CSV writes floats with
``repr``, so it reads back to the same bits as the Parquet file.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

PARQUET = "runs.parquet"
CSV = "runs.csv"


def _kind(values) -> str:
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, str) for v in present):
        return "string"
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return "int"
    return "float"


def to_columns(rows: list[dict], names: list[str]) -> dict:
    """Rows (dicts) to typed columns: int64, float64 (bools as 0/1) or strings."""
    rows = sorted(rows, key=lambda r: r["run_id"])
    cols = {}
    for name in names:
        values = [r.get(name) for r in rows]
        kind = _kind(values)
        if kind == "float":
            values = [math.nan if v is None else float(v) for v in values]
        cols[name] = values
    return cols


def write(out_dir: Path, rows: list[dict], names: list[str]) -> None:
    """Write both files atomically (a reader never sees half a table)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = to_columns(rows, names)
    table = pa.table({n: pa.array(v, type=_arrow_type(v)) for n, v in cols.items()})
    tmp = out_dir / (PARQUET + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, out_dir / PARQUET)
    tmp = out_dir / (CSV + ".tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for row in zip(*(cols[n] for n in names)):
            w.writerow([repr(v) if isinstance(v, float) else v for v in row])
    os.replace(tmp, out_dir / CSV)


def _arrow_type(values):
    import pyarrow as pa

    kind = _kind(values)
    return {"string": pa.string(), "int": pa.int64(), "float": pa.float64()}[kind]


def read(out_dir: Path) -> list[dict]:
    """The rows of ``DIR/runs.parquet`` (empty when there is none)."""
    path = Path(out_dir) / PARQUET
    if not path.exists():
        return []
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pylist()


def read_columns(out_dir: Path) -> dict:
    """``DIR/runs.parquet`` as ``{column: list}``."""
    import pyarrow.parquet as pq

    return pq.read_table(Path(out_dir) / PARQUET).to_pydict()
