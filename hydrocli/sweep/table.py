"""The results table of a sweep: one row per point, in the sweep's order.

Columns: ``point`` (the key's first 12 hex digits), the swept settings (full key paths,
with units), ``verdict`` (the class, hydrocli.sweep.manifest.verdict_class, or ``error``,
``timeout``, ``worker_died``, ``interrupted``, ``missing`` for a point without a
result), the metrics (the sweep's list, or every metric the runs have, with units),
then ``run_status``, ``reason``, ``kept`` (what the point kept on disk: run, preview or
none; hydrocli.sweep.policy), ``signals_hash`` (the checksum of its signals), ``run_id``
(of its run file, if it kept one) and ``path`` (of the file it kept: its run file, or its
preview's ``.npz``).  What a point does not have is null (an empty cell in table.csv).

Written as ``table.csv`` (units in the header: ``rms_error_pct [%]``) and as JSON lines,
``table.jsonl``, with ``table.schema.json`` giving each column's type and unit.  A float
column's numbers are all written as floats (``1.0``, never ``1``), so ``pandas.read_csv``
keeps it float64; ``pandas.read_json`` makes a float column of whole numbers int64 whatever
the text says, so the schema carries the dtypes to force, and a DataFrame loads in one line:
``pandas.read_json("table.jsonl", lines=True, precise_float=True, dtype=schema["dtype"])``
(without ``precise_float`` pandas rounds the floats' last digits).

With pyarrow installed (``pip install 'hydroservo[parquet]'``) the table is also written as
``table.parquet``: each column typed (float64, int64, bool, string; a missing value null),
its unit in the field's metadata, so ``pandas.read_parquet(path)`` or
``polars.read_parquet(path)`` loads it in one line with its types.
"""

from __future__ import annotations

import csv
import io
import json
import math
import operator
import re
from dataclasses import dataclass, field
from typing import Any

from hydrocli.core import units
from hydrocli.judge.metric_names import KEY_METRICS
from hydrocli.storage import atomic_write
from hydrocli.sweep.manifest import SweepDir
from hydrocli.config import ExperimentConfig, _first_model
from hydrocli.model.controllers import REGISTRY
from hydrocli.model.params import PlantParams
from hydrocli.model.references import QUANTITY_UNITS

TAIL = ("run_status", "reason", "kept", "signals_hash", "run_id", "path")


@dataclass
class Table:
    """Columns (names), their units and types, and the rows (dicts) of one sweep."""

    name: str
    columns: list[str]
    units: dict[str, str]
    types: dict[str, str]
    rows: list[dict[str, Any]] = field(default_factory=list)

    def column(self, name: str) -> list:
        return [r.get(name) for r in self.rows]

    def to_pandas(self):
        """A pandas DataFrame (pandas is not a dependency: install it to use this)."""
        import pandas as pd

        return pd.DataFrame(self.rows, columns=self.columns)

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for r in self.rows:
            out[r["verdict"]] = out.get(r["verdict"], 0) + 1
        return out


def param_unit(path: str, cfg=None) -> str:
    """Unit of a config setting, from its declared description (``[1/s]`` or a bare unit);
    the reference's offset and amplitude take the unit of ``cfg``'s reference quantity."""
    from pydantic import BaseModel

    if path in ("reference.offset", "reference.amplitude") and cfg is not None:

        return QUANTITY_UNITS[cfg.reference.quantity]

    parts = path.split(".")
    if parts[:2] == ["plant", "params"] and len(parts) == 3:
        try:
            return PlantParams.unit(parts[2])
        except Exception:
            return ""
    models = [ExperimentConfig]
    for i, part in enumerate(parts):
        found = None
        for m in models:
            f = m.model_fields.get(part)
            if f is not None:
                found = f
                break
        if found is None:
            return ""
        if i == len(parts) - 1:
            desc = found.description or ""
            m = re.search(r"\[([^\]]+)\]", desc)
            if m:
                return m.group(1)
            m = re.match(r"^([A-Za-z/^0-9.*]{1,8})(?:$| \()", desc)  # "Hz", "s", "Hz (chirp: ...)"
            return m.group(1) if m else ""
        if part == "controller":
            models = [c.Config for c in REGISTRY.values()]
        else:
            sub = _first_model(found.annotation)
            models = [sub] if isinstance(sub, type) and issubclass(sub, BaseModel) else []
    return ""


def _type(values) -> str:
    kinds = {type(v) for v in values if v is not None and v != ""}
    if kinds and kinds <= {bool}:
        return "boolean"
    if kinds and kinds <= {int}:
        return "integer"
    if kinds and kinds <= {int, float}:
        return "float"
    return "string"


class Lines:
    """One sweep's table rows and their formatted lines (table.csv's and table.jsonl's), kept
    between the rewrites of its tables (``build`` and ``write`` given ``lines=``): a point's
    row is made and formatted once, when its result comes (``add``) or at the first rewrite
    after it, and again only when the table's columns change (a metric that only a later
    point has).  The files are the same bytes as without it; the last tables of a sweep are
    written from lines made while its points ran."""

    def __init__(self):
        #: (columns, their kinds: "metric", "swept:<type>" or "") of the last build, and
        #: whether its metrics are the sweep's own list (not those the rows have)
        self.sig: tuple | None = None
        self.listed = False
        self._made: dict[str, tuple] = {}  # point key -> (its journal row, sig, its table row)
        self._text: dict[int, tuple] = {}  # id(a made row) -> (that row, csv line, json line)
        self._doc: dict | None = None
        self._points: dict[str, dict] = {}
        self._csv = io.StringIO()
        self._writer = csv.writer(self._csv, lineterminator="\n")
        #: (sig, its metric columns, swept columns, float columns, all columns): made once per sig
        self._cols: tuple | None = None

    def row(self, doc: dict, key: str, r: dict, swept: list[str], metrics: list[str], sig: tuple):
        """(the table row of point ``key`` with the journal row ``r``, whether it is new): the
        one made before for this very ``r`` and ``sig``, else a new one (kept)."""
        made = self._made.get(key)
        if made is not None and made[0] is r and made[1] == sig:
            return made[2], False
        self.use(doc)
        row = _row(self._points[key], r, swept, metrics)
        if made is not None:
            self._text.pop(id(made[2]), None)
        self._made[key] = (r, sig, row)
        self._text[id(row)] = (row, None, None)
        return row, True

    def use(self, doc: dict) -> None:
        """The sweep definition whose points the rows are of (sweep.json's; its points grow as
        they are made, hydrocli.sweep.making: the new ones are taken too)."""
        if doc is not self._doc:
            self._doc, self._points = doc, {p["key"]: p for p in doc["points"]}
        elif len(self._points) != len(doc["points"]):
            for p in doc["points"][len(self._points):]:
                self._points[p["key"]] = p

    def add(self, doc: dict, key: str, r: dict) -> None:
        """Make and format the row of a result that just came, with the columns of the last
        build (none yet, or a metric the table does not have: left to the next build)."""
        if self.sig is None or doc is not self._doc:
            return
        if key not in self._points:
            self.use(doc)
            if key not in self._points:
                return
        columns, kinds = self.sig
        metrics = [c for c, k in zip(columns, kinds) if k == "metric"]
        mets = r.get("metrics") or {}
        if not self.listed and not mets.keys() <= set(metrics):
            if metrics:
                return
            # the first result with metrics (the tables so far had the points alone): the
            # columns the next build will have, unless an earlier point's metrics differ
            i = columns.index("verdict") + 1
            columns, kinds = (*columns[:i], *mets, *columns[i:]), (*kinds[:i], *["metric"] * len(mets), *kinds[i:])
            self.sig, metrics = (columns, kinds), list(mets)
        sig, metrics, swept, floats, cols = self._columns()
        row, new = self.row(doc, key, r, swept, metrics, sig)
        if new:
            _floats_of(row, floats)
        self.text(row, cols)

    def _columns(self) -> tuple:
        """(sig, its metric columns, swept columns, float columns, every column) of ``self.sig``,
        made once per sig (a result's row and lines are made with them)."""
        got = self._cols
        if got is None or got[0] is not self.sig:
            columns, kinds = self.sig
            got = self._cols = (self.sig, [c for c, k in zip(columns, kinds) if k == "metric"],
                                [c for c, k in zip(columns, kinds) if k.startswith("swept:")],
                                [c for c, k in zip(columns, kinds) if k in ("metric", "swept:float")], list(columns))
        return got

    def reformat(self) -> None:
        """Forget the made rows' lines (their values were changed: formatted again when written)."""
        for k, (row, _, _) in list(self._text.items()):
            self._text[k] = (row, None, None)

    def text(self, row: dict, columns: list[str]) -> tuple[str, str]:
        """(csv line, json line) of a row of this table (kept for a made row)."""
        got = self._text.get(id(row))
        if got is not None and got[0] is row and got[1] is not None:
            return got[1], got[2]
        self._csv.seek(0)
        self._csv.truncate()
        self._writer.writerow([row[c] for c in columns])
        out = (self._csv.getvalue(), _LINE(row) + "\n")
        if got is not None and got[0] is row:
            self._text[id(row)] = (row, *out)
        return out


#: one encoder for every line (json.dumps makes one per call with allow_nan)
_LINE = json.JSONEncoder(allow_nan=False).encode


def named(name: str, names) -> list[str]:
    """The names of ``names`` that ``name`` means: itself, else each whose dotted path ends with
    it (``k3``: controller.gains.k3, as the sweep's command line takes a setting)."""
    if name in names:
        return [name]
    parts = name.split(".")
    return [k for k in names if k.split(".")[-len(parts):] == parts]


def swept_value(p: dict, k: str):
    """The value of swept setting ``k`` that point ``p`` (a definition's entry) ran with: the
    value its config had where the entry has it (``ran_with``, hydrocli.sweep.making: a setting
    the point does not set itself, an explicit point's or a random axis's, and a true/false the
    config reads as text), else its own; None if neither is known."""
    given = p.get("ran_with") or {}
    if k in given:
        return given[k]
    return p["params"].get(k)


def matches(v, text: str) -> bool:
    """Does the table value ``v`` read as ``text`` (a value given on the command line)?"""
    if isinstance(v, bool) or v is None or isinstance(text, bool):
        return str(v).lower() == str(text).lower()
    if isinstance(v, (int, float)):
        try:
            return float(text) == float(v)
        except (TypeError, ValueError):
            return False
    return str(v) == str(text)


def shown_as(v, text: str) -> bool:
    """Is the number ``v`` the value ``text`` shows, to the digits ``text`` has (``740.576`` or
    ``740.6`` for a random point's 740.5759220128007, as ``show`` and a figure print it)?"""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        want = float(text)
    except (TypeError, ValueError):
        return False
    digits = str(text).strip().lstrip("+-").lower().split("e")[0].replace(".", "").lstrip("0")
    if not digits.isdigit():
        return False
    return float(f"{float(v):.{len(digits)}g}") == want


def with_value(items: list, value_of, text: str) -> list:
    """The ``items`` whose value (``value_of(item)``) reads as ``text``: exactly (``matches``), or,
    where none does, as printed (``shown_as``: 740.6 for a drawn 740.5759220128007)."""
    exact = [i for i in items if matches(value_of(i), text)]
    return exact or [i for i in items if shown_as(value_of(i), text)]


def _row(p: dict, r: dict, swept: list[str], metrics: list[str]) -> dict[str, Any]:
    row: dict[str, Any] = {"point": p["key"][:12]}
    for k in swept:
        row[k] = swept_value(p, k)
    if p.get("invalid"):  # (a value that may not fit its column, a typo, left out: its reason names it)
        for k in swept:
            if not isinstance(row[k], (int, float, type(None))):
                row[k] = None
    row["verdict"] = r.get("class", "missing")
    mets = r.get("metrics", {})
    for m in metrics:
        v = mets.get(m)
        v = None if v is None else v[0]
        row[m] = None if v is None or (isinstance(v, float) and math.isnan(v)) else v
    for k in TAIL:  # (what a point does not have is null: an empty cell in table.csv)
        row[k] = r.get(k) or None
    return row


def build(sd: SweepDir, doc: dict, rows: dict[str, dict], lines: Lines | None = None) -> Table:
    """The table of a sweep definition ``doc`` (sweep.json) and its journal ``rows``; with
    ``lines``, the rows made before for the same results and columns are taken from it."""
    swept: list[str] = doc.get("swept", [])
    wanted = doc.get("metrics")
    metric_units: dict[str, str] = {}
    for p in doc["points"]:
        r = rows.get(p["key"])
        mets = (r or {}).get("metrics")
        if mets and not mets.keys() <= metric_units.keys():
            for m, (_, u) in mets.items():
                metric_units.setdefault(m, u)
    metrics = list(wanted) if wanted else list(metric_units)
    columns = ["point", *swept, "verdict", *metrics, *TAIL]
    units = {k: doc.get("units", {}).get(k, "") for k in swept}
    units.update({m: metric_units.get(m, "") for m in metrics})
    # (a point whose config did not validate, hydrocli.sweep.making, may hold a value of another
    # type, a typo: the column's type is that of the others, and its cell empty if it does not fit)
    swept_types = {k: _type([swept_value(p, k) for p in doc["points"] if not p.get("invalid")]) for k in swept}
    out, new = [], []
    sig = None
    if lines is not None:
        mset = set(metrics)
        sig = (tuple(columns), tuple("metric" if c in mset else ("swept:" + swept_types[c] if c in swept_types
                                                                 else "") for c in columns))
    for p in doc["points"]:
        r = rows.get(p["key"])
        if r is not None and lines is not None:
            row, made = lines.row(doc, p["key"], r, swept, metrics, sig)
        else:
            row, made = _row(p, r or {}, swept, metrics), True
        out.append(row)
        if made:
            new.append(row)
    types = dict(swept_types)
    types.update({c: _type([row[c] for row in out]) for c in ("point", "verdict", *TAIL)})
    for m in metrics:
        types[m] = "float"
    types = {c: types[c] for c in columns}
    # (the rows made before were made floats by the same kinds of columns; the others' types are
    # text, unless a column of theirs holds numbers only: then every row, as without ``lines``)
    if all(types[c] == "string" for c in ("point", "verdict", *TAIL)):
        _floats(new, types)
    else:
        _floats(out, types)
        if lines is not None:
            lines.reformat()
    if lines is not None:
        lines.sig, lines.listed = sig, bool(wanted)
        lines.use(doc)
    return Table(sd.name, columns, units, types, out)


def _floats(rows: list[dict], types: dict[str, str]) -> list[dict]:
    """``rows`` with every number of a float column made a float (an int 0 of a metric, or the
    1 among 0.5 and 2 of a swept setting), so table.jsonl and table.csv write it with a decimal
    point (``0.0``) and a reader's type inference keeps the column float (pandas: float64)."""
    cols = [c for c, ty in types.items() if ty == "float"]
    for r in rows:
        _floats_of(r, cols)
    return rows


def _floats_of(r: dict, cols: list[str]) -> None:
    """``_floats`` of one row over its float columns ``cols``."""
    for c in cols:
        v = r.get(c)
        if type(v) is not float and isinstance(v, int) and not isinstance(v, bool):
            r[c] = float(v)


def _header(t: Table, c: str) -> str:
    u = t.units.get(c, "")
    return f"{c} [{u}]" if u else c


def format_rows(t: Table, lines: Lines) -> None:
    """Make the table lines of every row of ``t`` (built with ``lines``) that has none yet, as
    ``write`` would: a resume's stored rows, formatted while its workers start rather than in
    its last rewrite (1,000 rows of 49 columns: about 80 ms)."""
    for r in t.rows:
        lines.text(r, t.columns)


def write(sd: SweepDir, t: Table, lines: Lines | None = None) -> None:
    """table.csv, table.jsonl, table.schema.json and (pyarrow installed) table.parquet, each
    replaced atomically; with ``lines`` (the table built with them), each row's lines as
    made before."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([_header(t, c) for c in t.columns])
    # (the csv writer writes None as an empty field and a float as its repr, as the table wants)
    if lines is not None:
        made = [lines.text(r, t.columns) for r in t.rows]
        buf.write("".join([m[0] for m in made]))
        jsonl = "".join([m[1] for m in made])
    else:
        cells = operator.itemgetter(*t.columns) if len(t.columns) > 1 else (lambda r: (r[t.columns[0]],))
        w.writerows(map(cells, t.rows))
        jsonl = "".join([_LINE(r) + "\n" for r in t.rows])
    atomic_write(sd.path / "table.csv", buf.getvalue())
    atomic_write(sd.path / "table.jsonl", jsonl)
    schema = {"sweep": t.name,
              "load": "pandas.read_json('table.jsonl', lines=True, precise_float=True, dtype=schema['dtype'])",
              "dtype": {c: "float64" for c in t.columns if t.types[c] == "float"},
              "columns": [{"name": c, "type": t.types[c], "unit": t.units.get(c, "")} for c in t.columns]}
    atomic_write(sd.path / "table.schema.json", json.dumps(schema, indent=1))
    data = parquet_bytes(t, jsonl.encode())
    if data is not None:
        atomic_write(sd.path / "table.parquet", data)


_ARROW = {"float": "float64", "integer": "int64", "boolean": "bool_", "string": "string"}


def prepare() -> None:
    """Load what ``write`` uses for Parquet, if pyarrow is installed: its modules and the
    first use of its JSON reader and Parquet writer (a one-row table), about 0.1 s in all,
    which a sweep spends while its first points run, not after its last."""
    t = Table("prepare", ["x"], {"x": ""}, {"x": "float"}, [{"x": 0.0}])
    parquet_bytes(t, b'{"x": 0.0}\n')


def parquet_bytes(t: Table, jsonl: bytes | None = None) -> bytes | None:
    """The table as Parquet (pyarrow), or None when pyarrow is not installed.

    ``jsonl``, the table's rows as table.jsonl holds them, is read by pyarrow's own JSON
    reader against the schema (no Python object per cell, and pandas is not imported: a
    ``pyarrow.array`` of Python values imports it, 0.2 s); a row it cannot take as typed
    (a string column holding a number) makes the table from the rows' values instead."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return None
    fields = [pa.field(c, getattr(pa, _ARROW[t.types[c]])(), metadata={"unit": t.units.get(c, "")})
              for c in t.columns]
    schema = pa.schema(fields, metadata={"sweep": t.name})
    table = None
    if jsonl and t.rows:
        import pyarrow.json as pj

        try:
            read = pj.read_json(pa.py_buffer(jsonl), parse_options=pj.ParseOptions(
                explicit_schema=schema, unexpected_field_behavior="ignore"))
            # (the columns as read, with the schema's metadata: ``Table.cast`` would import
            # pyarrow.compute, 0.1 s, for types that are already the schema's)
            table = pa.Table.from_arrays(read.select(schema.names).columns, schema=schema)
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError, pa.ArrowTypeError, KeyError, TypeError):
            table = None
    if table is None:
        arrays = []
        for c, f in zip(t.columns, fields):
            vals = [r.get(c) for r in t.rows]
            if t.types[c] == "string":
                vals = [None if v is None else str(v) for v in vals]
            arrays.append(pa.array(vals, type=f.type))
        table = pa.Table.from_arrays(arrays, schema=schema)
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return sink.getvalue().to_pybytes()


def read(sd: SweepDir) -> Table:
    """The stored table (table.jsonl with its schema)."""
    schema = json.loads((sd.path / "table.schema.json").read_text())
    cols = [c["name"] for c in schema["columns"]]
    rows = [json.loads(line) for line in (sd.path / "table.jsonl").read_text().splitlines() if line.strip()]
    types = {c["name"]: c["type"] for c in schema["columns"]}
    return Table(sd.name, cols, {c["name"]: c["unit"] for c in schema["columns"]}, types, _floats(rows, types))


def format_text(t: Table, columns: list[str] | None = None) -> str:
    """The table as aligned text (for ``hydroservo sweep show``), each column in its display unit
    (bar, mm, µm for a spool, kN: hydrocli.core.units, from the column's largest value).  Without
    ``columns``: the point, the swept settings, the verdict and the key metrics it has
    (``KEY_METRICS``, as ``hydroservo list``), and a last line naming how many more there are."""
    more: list[str] = []  # (the columns not shown)
    if columns:
        cols = list(columns)
    else:
        swept = t.columns[1:t.columns.index("verdict")] if "verdict" in t.columns else []
        key = [m for m in KEY_METRICS if m in t.columns and m != "stable"]  # (the verdict says it)
        cols = ["point", *swept, "verdict", *key] if "verdict" in t.columns else list(t.columns)
        if any(r.get("reason") and r.get("verdict") != "stable" for r in t.rows):  # (why a point is not)
            cols.append("reason")
        more = [c for c in t.columns if c not in cols]

    shown = {}
    for c in cols:
        u = t.units.get(c, "")
        vals = [abs(r[c]) for r in t.rows if isinstance(r.get(c), float) and math.isfinite(r[c])]
        d, k = units.shown(u, max(vals), of=c) if u and vals else (u, 1.0)
        shown[c] = ("" if d == "1" else d, k)  # (a dimensionless column has no unit to show)

    def cell(c, v) -> str:
        if v is None or v == "":
            return "-"
        if isinstance(v, float):
            return f"{v * shown[c][1]:.4g}"
        return units.in_text(v) if c == "reason" else str(v)

    def header(c) -> str:
        u = shown[c][0]
        return f"{c} [{u}]" if u else c

    # (without columns, a reason only where a point is not stable: a stable point's is long and says so)
    quiet = not columns
    body = [[cell(c, None if quiet and c == "reason" and r.get("verdict") == "stable" else r.get(c)) for c in cols]
            for r in t.rows]
    head = [header(c) for c in cols]
    widths = [max([len(h)] + [len(b[i]) for b in body]) for i, h in enumerate(head)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths)).rstrip()]
    lines += ["  ".join(v.ljust(w) for v, w in zip(b, widths)).rstrip() for b in body]
    if more:
        some = ", ".join(more[:6]) + (", ..." if len(more) > 6 else "")
        lines.append(f"({len(more)} more columns: {some}; -c NAME,NAME... to show them, --json for every column)")
    return "\n".join(lines)
