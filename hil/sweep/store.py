"""The results of a sweep: one Parquet file, one row per run, written as the runs finish.

While a sweep runs, rows are written in small Parquet parts beside the results file
(`RESULTS.parquet.parts/part-000001.parquet`, each written to a temporary name and renamed, so a
part is whole or absent). At the end the parts and any earlier results are compacted into
RESULTS.parquet (sorted by point, the last row of a key kept) and the parts are removed. After an
interruption, `--resume` reads the results file and the parts and skips every key found there
whose status is not "lost".
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

from hil.errors import HilError


def _pa():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise HilError("sweep results need pyarrow: pip install pyarrow") from None
    return pa, pq


def read_table(path: str | Path):
    """A results file (or a parts directory) as one pyarrow Table."""
    pa, pq = _pa()
    try:
        return pq.read_table(str(path))
    except FileNotFoundError:
        raise HilError(f"results not found: {path}") from None
    except (OSError, ValueError, pa.ArrowException) as exc:  # not Parquet, truncated, a directory...
        raise HilError(f"cannot read results {path}: {' '.join(str(exc).split())}") from None


def _concat(tables):
    pa, _ = _pa()
    tables = [t for t in tables if t.num_rows]
    if not tables:
        return None
    return pa.concat_tables(tables, promote_options="permissive")


META_KEY = b"hil.sweep"
TEXT_COLUMNS = ("key", "status", "error", "worker", "controller_trip")


def _typed(table):
    """Columns that were empty in every row of a part get their real type (text or float)."""
    pa, _ = _pa()
    from hil.sweep.spec import RUN_INPUTS

    for i, f in enumerate(table.schema):
        if pa.types.is_null(f.type):
            kind = RUN_INPUTS.get(f.name, (float if "." in f.name else None,))[0]
            typ = pa.string() if (f.name in TEXT_COLUMNS or kind in (str, tuple)) else (
                pa.float64() if kind is float else None)
            if typ is not None:
                table = table.set_column(i, pa.field(f.name, typ), table.column(i).cast(typ))
    return table


def sweep_meta(table) -> dict:
    """The spec's description stored with the results (axes, method, seed), or {}."""
    import json

    md = table.schema.metadata or {}
    return json.loads(md[META_KEY]) if META_KEY in md else {}


class ResultStore:
    def __init__(self, path: str | Path, resume: bool = False, force: bool = False,
                 flush_rows: int = 16, flush_s: float = 10.0, meta: dict | None = None) -> None:
        import json

        self.meta = {META_KEY: json.dumps(meta or {}).encode()}
        self.path = Path(path)
        self.parts = self.path.with_name(self.path.name + ".parts")
        self.flush_rows = flush_rows
        self.flush_s = flush_s
        self.buffer: list[dict] = []
        self.last_flush = time.monotonic()
        self.written = 0
        exists = self.path.exists() or (self.parts.is_dir() and any(self.parts.glob("*.parquet")))
        if exists and not (resume or force):
            raise HilError(f"{self.path} exists (or its parts from an interrupted sweep): "
                           "--resume to go on with it, --force to start again")
        if force and not resume:
            if self.path.exists():
                self.path.unlink()
            for f in self.parts.glob("*.parquet") if self.parts.is_dir() else ():
                f.unlink()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:  # a parent is a regular file, no permission, ...
            raise HilError(f"cannot write results {self.path}: {exc.strerror or exc} "
                           f"({self.path.parent} is not a directory we can create)") from None
        try:  # the parts directory now, not at the first flush after the first runs
            self.parts.mkdir(exist_ok=True)
        except OSError as exc:  # /proc, a read-only or full file system, ...
            raise HilError(f"cannot write results {self.path}: cannot make {self.parts.name}: "
                           f"{exc.strerror or exc}") from None
        if self.path.exists() and not self.path.is_file():
            raise HilError(f"cannot write results {self.path}: not a regular file")
        self.n_part = max((int(f.name[5:-8]) for f in self._part_files()), default=0)

    def _part_files(self) -> list[Path]:
        if not self.parts.is_dir():
            return []
        files = sorted(self.parts.glob("part-*.parquet"))
        odd = [f for f in files if not re.fullmatch(r"part-\d{1,12}\.parquet", f.name)]
        if odd:
            raise HilError(f"{odd[0]}: not a part this sweep wrote (part-NNNNNN.parquet): move it out of "
                           f"{self.parts}")
        return files

    def existing(self):
        """Everything already stored (results file, then parts), or None."""
        pa, _ = _pa()
        tables = []
        if self.path.exists():
            tables.append(read_table(self.path))
        tables += [read_table(f) for f in self._part_files()]
        for t, f in zip(tables, ([self.path] if self.path.exists() else []) + self._part_files()):
            missing = [c for c in ("key", "status", "point") if c not in t.column_names]
            if missing:
                raise HilError(f"{f}: no {missing[0]!r} column: not a hil sweep results file")
        try:
            return _concat(tables)
        except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
            raise HilError(f"the results of {self.path} do not fit together: {exc}") from None

    def done_keys(self) -> set[str]:
        t = self.existing()
        if t is None:
            return set()
        keys = t.column("key").to_pylist()
        status = t.column("status").to_pylist()
        last = dict(zip(keys, status))
        return {k for k, s in last.items() if s != "lost"}

    def add(self, row: dict) -> None:
        self.buffer.append({k: v for k, v in row.items() if not k.startswith("_")})
        if len(self.buffer) >= self.flush_rows or time.monotonic() - self.last_flush >= self.flush_s:
            self.flush()

    def flush(self) -> None:
        self.last_flush = time.monotonic()
        if not self.buffer:
            return
        pa, pq = _pa()
        self.parts.mkdir(parents=True, exist_ok=True)
        self.n_part += 1
        final = self.parts / f"part-{self.n_part:06d}.parquet"
        tmp = final.with_suffix(".tmp")
        table = _typed(pa.Table.from_pylist(self.buffer))
        pq.write_table(table.replace_schema_metadata(self.meta), str(tmp))
        os.replace(tmp, final)
        self.written += len(self.buffer)
        self.buffer = []

    def compact(self) -> int:
        """Results file = earlier results + parts, one row per key (the last), sorted by point."""
        import pyarrow.compute as pc

        self.flush()
        pa, pq = _pa()
        t = self.existing()
        if t is None:
            return 0
        keys = t.column("key").to_pylist()
        last = {k: i for i, k in enumerate(keys)}
        t = t.take(pa.array(sorted(last.values()), type=pa.int64()))
        t = t.take(pc.sort_indices(t, sort_keys=[("point", "ascending"), ("key", "ascending")]))
        tmp = self.path.with_name(self.path.name + ".tmp")
        pq.write_table(t.replace_schema_metadata(self.meta), str(tmp))
        os.replace(tmp, self.path)
        for f in self._part_files():
            f.unlink()
        try:
            self.parts.rmdir()
        except OSError:
            pass
        return t.num_rows
