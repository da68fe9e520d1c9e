"""Log tables: every log, ours or foreign, read into the one canonical table.

Canonical log table (pandas DataFrame, SI units)::

    t [s]  u [PWM counts, mean of left/right as applied]  r [PWM counts, excitation]
    theta [rad, firmware tilt estimate]  omega [rad/s, gyro rate]  x [m]  v [m/s]

plus, when the source has them, the raw columns ``acc_x acc_y acc_z gyro_x
gyro_y gyro_z`` (MPU-6050 LSB), ``enc_l enc_r`` (counts), ``pwm_l pwm_r``,
``seq``, ``flags`` and ``fall`` (1 where the source flags a fall). A canonical
column the source does not provide is NaN and listed in ``df.attrs["missing"]``.
``df.attrs`` also carries ``source``, ``format``, ``rate`` (nominal, Hz),
``calibration``, ``hello``, ``excitation``, ``resets``, ``notes`` and
``quality`` (:meth:`LogQuality.to_dict`).

Foreign logs (CSV, Parquet) are mapped with ``columns`` (canonical name ->
source column, a name or a 0-based position), ``units`` (canonical name ->
unit, see :data:`UNITS`) and ``rate`` (Hz, when there is no time column).
Without a mapping, common names are recognised (``timestamp``, ``angle``,
``angle_dt``, ``gyro``, ``pwm``, ``pos``, ``pos_dt``, ...), CSV lines quoted
as one field are unquoted, a header that does not match the data is ignored,
and degrees are recognised from their size; every such guess is written to
``df.attrs["notes"]``.
"""

from __future__ import annotations

import csv
import gzip
import io
import json
import math
from pathlib import Path
from typing import Mapping

import numpy as np
import pandas as pd

from twsbr.errors import LogFormatError, ParameterError
from twsbr.datasets.mcaplog import EVENTS_TOPIC, EXCITATION_TOPIC, TELEMETRY_TOPIC, Calibration, read_mcap
from twsbr.datasets.quality import check_log

__all__ = ["CANONICAL", "RAW_COLUMNS", "RAW_TELEMETRY", "UNITS", "ALIASES", "load_log", "save_log", "log_format",
           "canonical_table", "raw_to_canonical", "save_raw_telemetry"]

CANONICAL = ("t", "u", "r", "theta", "omega", "x", "v")
RAW_COLUMNS = ("acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z", "enc_l", "enc_r", "pwm_l", "pwm_r",
               "seq", "flags", "fall")

#: Unit name -> factor to SI, per canonical quantity. ``u``/``r``: ``percent``
#: means +-100 <-> +-255 counts, ``duty`` means +-1 <-> +-255.
UNITS = {
    "t": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9, "min": 60.0},
    "theta": {"rad": 1.0, "deg": math.pi / 180, "mrad": 1e-3, "e4": 1e-4},
    "omega": {"rad/s": 1.0, "deg/s": math.pi / 180, "dps": math.pi / 180, "rpm": 2 * math.pi / 60,
              "lsb": math.pi / 180 / 131.0},
    "u": {"counts": 1.0, "count": 1.0, "pwm": 1.0, "percent": 2.55, "%": 2.55, "duty": 255.0},
    "x": {"m": 1.0, "cm": 1e-2, "mm": 1e-3},
    "v": {"m/s": 1.0, "cm/s": 1e-2, "mm/s": 1e-3},
}
UNITS["r"] = UNITS["u"]

#: Column names recognised without a mapping (lower case) -> canonical name.
ALIASES = {
    "t": ("t", "time", "timestamp", "time_s", "t_s", "seconds", "sec", "stamp"),
    "u": ("u", "pwm", "cmd", "command", "control", "output", "motor", "pwm_cmd"),
    "r": ("r", "excitation", "dither", "perturbation"),
    "theta": ("theta", "angle", "pitch", "tilt", "theta_rad", "angle_rad"),
    "omega": ("omega", "angle_dt", "gyro", "gyro_rate", "pitch_rate", "theta_dot", "dtheta", "omega_rad_s"),
    "x": ("x", "pos", "position", "x_m"),
    "v": ("v", "pos_dt", "vel", "velocity", "speed"),
    "fall": ("fall", "fallen", "state", "status_fall"),
    "dt": ("dt", "delta_t", "interval"),
    "segment": ("source_file", "file", "run", "episode", "segment"),
}
_TRUE_WORDS = {"1", "true", "yes", "y", "fall", "fallen", "done", "down", "fell"}
_FALSE_WORDS = {"0", "false", "no", "n", "not done", "upright", "ok", "", "nan", "balancing"}


def log_format(path) -> str:
    """``"mcap"``, ``"csv"`` or ``"parquet"`` from the extension or the first bytes."""
    p = Path(path)
    ext = p.suffix.lower()
    if ext == ".gz":
        ext = Path(p.stem).suffix.lower()
        if ext in (".csv", ".txt", ".tsv", ".dat"):
            return "csv"
        raise LogFormatError(f"{p}: unknown log format; a compressed log must be .csv.gz")
    if ext == ".mcap":
        return "mcap"
    if ext in (".csv", ".txt", ".tsv", ".dat"):
        return "csv"
    if ext in (".parquet", ".pq"):
        return "parquet"
    try:
        with open(p, "rb") as fh:
            head = fh.read(8)
    except FileNotFoundError:
        raise LogFormatError(f"{p}: no such file") from None
    except OSError as exc:
        raise LogFormatError(f"{p}: cannot read ({exc})") from None
    if head.startswith(b"\x89MCAP"):
        return "mcap"
    if head.startswith(b"PAR1"):
        return "parquet"
    raise LogFormatError(f"{p}: unknown log format {ext or '(no extension)'!r}; expected .mcap, .csv or .parquet")


def _raw_parquet_doc(path: Path):
    try:
        import pyarrow.parquet as pq

        meta = pq.read_schema(path).metadata or {}
    except ImportError as exc:
        raise LogFormatError(f"{path}: reading Parquet needs pyarrow ({exc})") from None
    except Exception as exc:  # noqa: BLE001 - pyarrow raises many kinds
        raise LogFormatError(f"{path}: not a readable Parquet file ({exc})") from None
    if RAW_META_KEY not in meta:
        return None
    try:
        doc = json.loads(meta[RAW_META_KEY])
    except json.JSONDecodeError:
        raise LogFormatError(f"{path}: damaged twsbr metadata") from None
    return doc if doc.get("format") == "twsbr.raw-telemetry" else None


def load_log(path, *, columns: Mapping[str, str] | None = None, units: Mapping[str, str] | None = None,
             rate: float | None = None) -> pd.DataFrame:
    """Read a log (our MCAP, CSV or Parquet) into the canonical table, with its quality report.

    Parameters
    ----------
    path : path-like
        The log file.
    columns : mapping, optional
        Canonical (or raw) column name -> source column name or 0-based index,
        e.g. ``{"t": "timestamp", "theta": "angle", "u": "pwm"}``.
    units : mapping, optional
        Canonical column -> unit of the source, e.g. ``{"theta": "deg", "u": "percent"}``.
    rate : float, optional
        Sample rate [Hz] for logs without a time column (also overrides ``dt`` columns).

    Returns
    -------
    pandas.DataFrame
        The canonical table; ``df.attrs["quality"]`` is the :class:`~twsbr.datasets.LogQuality` as a dict.

    Raises
    ------
    LogFormatError
        If the file cannot be read or mapped (unknown column, no time and no ``rate``, ...).
    """
    path = Path(path)
    if not path.exists():
        raise LogFormatError(f"{path}: no such file")
    if rate is not None and not (rate > 0 and math.isfinite(rate)):
        raise ParameterError(f"rate must be a positive number of Hz, got {rate}")
    fmt = log_format(path)
    if fmt == "mcap":
        if columns or units:
            raise ParameterError("--columns/--units apply to foreign logs (CSV, Parquet), not to MCAP")
        df = _load_mcap(path)
    elif fmt == "csv":
        text = _read_text(path)
        if text.startswith(RAW_CSV_MARKER):
            if columns or units:
                raise ParameterError("--columns/--units apply to foreign logs, not to a twsbr telemetry table")
            head, _, body = text.partition("\n")
            try:
                doc = json.loads(head[len(RAW_CSV_MARKER):])
            except json.JSONDecodeError:
                raise LogFormatError(f"{path}: damaged twsbr header line") from None
            try:
                table = pd.read_csv(io.StringIO(body), dtype=np.int64)
                col = {k: table[k].to_numpy() for k in RAW_TELEMETRY}
            except (KeyError, ValueError) as exc:
                raise LogFormatError(f"{path}: not a valid raw telemetry table ({exc})") from None
            df = _raw_table(path, doc, col)
        else:
            raw, notes = _read_csv(path, text)
            df = canonical_table(raw, columns=columns, units=units, rate=rate, notes=notes)
    else:
        doc = _raw_parquet_doc(path)
        if doc is not None:
            if columns or units:
                raise ParameterError("--columns/--units apply to foreign logs, not to a twsbr telemetry table")
            df = _load_raw_parquet(path, doc)
            df.attrs["source"] = str(path)
            df.attrs["format"] = "parquet"
            df.attrs["quality"] = check_log(df).to_dict()
            return df
        try:
            raw = pd.read_parquet(path)
        except ImportError as exc:
            raise LogFormatError(f"{path}: reading Parquet needs pyarrow ({exc})") from None
        except Exception as exc:  # noqa: BLE001 - pyarrow raises many kinds
            raise LogFormatError(f"{path}: not a readable Parquet file ({exc})") from None
        attrs = dict(raw.attrs)
        df = canonical_table(raw, columns=columns, units=units, rate=rate, notes=[])
        for k, v in attrs.items():
            df.attrs.setdefault(k, v)
    df.attrs["source"] = str(path)
    df.attrs["format"] = fmt
    df.attrs["quality"] = check_log(df).to_dict()
    return df


# ---------------------------------------------------------------------------
# MCAP (ours)
# ---------------------------------------------------------------------------


def _load_mcap(path: Path) -> pd.DataFrame:
    contents = read_mcap(path)
    tel = contents.topic_messages(TELEMETRY_TOPIC)
    notes = []
    if contents.truncated:
        notes.append(f"MCAP file is truncated ({contents.error}); run `twsbr recover` to repair it")
    if not tel:
        raise LogFormatError(f"{path}: no telemetry in this MCAP file"
                             + (" (it is truncated: try `twsbr recover`)" if contents.truncated else ""))
    rows = json.loads(b"[" + b",".join(m.data for m in tel) + b"]")
    pub_ns = np.array([m.publish_time for m in tel], dtype=np.int64)
    keys = RAW_TELEMETRY
    try:
        arr = np.array([[row[k] for k in keys] for row in rows], dtype=np.int64)
    except (KeyError, TypeError) as exc:
        raise LogFormatError(f"{path}: telemetry message without field {exc}") from None
    col = {k: arr[:, i] for i, k in enumerate(keys)}
    cal = Calibration.from_dict(contents.meta_json("twsbr.calibration")) if "twsbr.calibration" in contents.metadata \
        else Calibration()
    df, reset_times = raw_to_canonical(col, cal, publish_ns=pub_ns)
    events = [json.loads(m.data) for m in contents.topic_messages(EVENTS_TOPIC)]
    excitation = [json.loads(m.data) for m in contents.topic_messages(EXCITATION_TOPIC)]
    hello = contents.meta_json("twsbr.hello")
    df.attrs.update({
        "rate": float(hello.get("loop_hz", cal.loop_hz)) if hello else float(cal.loop_hz),
        "calibration": cal.to_dict(),
        "hello": hello,
        "excitation": contents.meta_json("twsbr.excitation") or (excitation[0] if excitation else {}),
        "excitation_log": excitation,
        "session": contents.meta_json("twsbr.session"),
        "summary": contents.meta_json("twsbr.summary"),
        "events": events,
        "resets": reset_times,
        "truncated": contents.truncated,
        "missing": [],
        "notes": notes,
    })
    return df


#: Columns of a raw telemetry table (the TELEMETRY fields, plus the logger's reset counter).
RAW_TELEMETRY = ("seq", "t_us", "boot", "ax", "ay", "az", "gx", "gy", "gz", "enc_l", "enc_r", "pwm_l", "pwm_r", "r",
                 "theta_e4", "flags")


def raw_to_canonical(col: Mapping[str, np.ndarray], cal: Calibration, *, publish_ns=None):
    """The canonical table from raw TELEMETRY columns (as on the wire) and a calibration.

    Parameters
    ----------
    col : mapping of str -> ndarray (N,)
        The :data:`RAW_TELEMETRY` columns, integers.
    cal : Calibration
        IMU scales, gyro axis, encoder counts per revolution, wheel radius.
    publish_ns : ndarray (N,), optional
        Host-mapped device times [ns] (MCAP ``publish_time``): they place each
        boot segment on the host's time axis; without them segments follow
        each other one period apart.

    Returns
    -------
    df : pandas.DataFrame
    reset_times : list of float
        Start [s] of each boot segment after the first.
    """
    col = {k: np.asarray(col[k], dtype=np.int64) for k in RAW_TELEMETRY}
    order = np.lexsort((np.arange(len(col["seq"])), col["boot"]))
    if not np.all(order == np.arange(len(order))):
        col = {k: v[order] for k, v in col.items()}
        if publish_ns is not None:
            publish_ns = np.asarray(publish_ns)[order]
    n = len(col["seq"])
    t = np.empty(n)
    boots = col["boot"]
    breaks = np.flatnonzero(np.diff(boots) != 0) + 1
    starts = np.concatenate(([0], breaks)).astype(int)
    stops = np.concatenate((breaks, [n])).astype(int)
    t0_ns = int(publish_ns[0]) if publish_ns is not None and n else 0
    period = 1.0 / max(cal.loop_hz, 1.0)
    reset_times = []
    for a, b in zip(starts.tolist(), stops.tolist()):
        tu = col["t_us"][a:b]
        unwrapped = tu + 2**32 * np.concatenate(([0], np.cumsum(np.diff(tu) < -(2**31))))
        start = (int(publish_ns[a]) - t0_ns) * 1e-9 if publish_ns is not None else 0.0
        if a > 0:
            # A device faster than real time (the simulator) can start its next boot "before" the
            # previous one ended on the host clock: keep one monotonic time axis.
            start = max(start, float(t[a - 1]) + period)
        t[a:b] = start + (unwrapped - unwrapped[0]) * 1e-6
        if a > 0:
            reset_times.append(float(t[a]))
    theta = col["theta_e4"] * cal.theta_lsb
    gyro = np.stack([col["gx"], col["gy"], col["gz"]], axis=1)
    axis = min(max(abs(int(cal.gyro_pitch)), 1), 3) - 1
    sign = -1.0 if cal.gyro_pitch < 0 else 1.0
    omega = sign * gyro[:, axis] / cal.gyro_lsb_per_dps * (math.pi / 180)
    alpha = (col["enc_l"] + col["enc_r"]) * (math.pi / cal.counts_per_rev)
    x = cal.wheel_radius * (alpha + theta)
    v = np.full(n, np.nan)
    for a, b in zip(starts.tolist(), stops.tolist()):
        if b - a >= 2:
            v[a:b] = np.gradient(x[a:b], t[a:b])
    df = pd.DataFrame({
        "t": t, "u": (col["pwm_l"] + col["pwm_r"]) / 2.0, "r": col["r"].astype(float), "theta": theta,
        "omega": omega, "x": x, "v": v,
        "acc_x": col["ax"], "acc_y": col["ay"], "acc_z": col["az"],
        "gyro_x": col["gx"], "gyro_y": col["gy"], "gyro_z": col["gz"],
        "enc_l": col["enc_l"], "enc_r": col["enc_r"], "pwm_l": col["pwm_l"], "pwm_r": col["pwm_r"],
        "seq": col["seq"], "flags": col["flags"],
    })
    return df, reset_times


#: Parquet schema-metadata key of a raw telemetry table written by :func:`save_raw_telemetry`.
RAW_META_KEY = b"twsbr.log"


def save_raw_telemetry(path, col: Mapping[str, np.ndarray], meta: Mapping) -> None:
    """Write raw TELEMETRY columns as a self-describing table (atomically), read back by :func:`load_log`.

    ``.csv`` / ``.csv.gz``: a first line ``# twsbr.raw-telemetry {json}`` with
    the metadata, then the integer columns (gzip with no timestamp, so the bytes
    depend on the content only; readable by any CSV tool with ``#`` comments).
    ``.parquet``: the columns with the metadata under the schema key
    :data:`RAW_META_KEY` (needs pyarrow). ``meta`` must hold ``calibration``
    (a :class:`Calibration` dict) and may hold anything JSON-serialisable.
    """
    from twsbr.files import atomic_write_bytes

    path = Path(path)
    doc = {"format": "twsbr.raw-telemetry", "version": 1, **meta}
    name = path.name.lower()
    if name.endswith(".csv") or name.endswith(".csv.gz"):
        arrays = [np.asarray(col[k], dtype=np.int64) for k in RAW_TELEMETRY]
        lines = [RAW_CSV_MARKER + json.dumps(doc, sort_keys=True), ",".join(RAW_TELEMETRY)]
        lines += [",".join(map(str, row)) for row in zip(*(a.tolist() for a in arrays))]
        data = ("\n".join(lines) + "\n").encode()
        if name.endswith(".gz"):
            buf = io.BytesIO()
            with gzip.GzipFile(filename="", mode="wb", fileobj=buf, compresslevel=9, mtime=0) as gz:
                gz.write(data)
            data = buf.getvalue()
        atomic_write_bytes(path, data)
        return
    if not name.endswith((".parquet", ".pq")):
        raise LogFormatError(f"{path}: a raw telemetry table is .csv, .csv.gz or .parquet")
    import pyarrow as pa
    import pyarrow.parquet as pq

    wide = {"t_us": np.int64, "seq": np.int32, "boot": np.int32, "enc_l": np.int32, "enc_r": np.int32}
    arrays = {k: pa.array(np.asarray(col[k], dtype=np.int64).astype(wide.get(k, np.int16))) for k in RAW_TELEMETRY}
    table = pa.table(arrays)
    table = table.replace_schema_metadata({RAW_META_KEY: json.dumps(doc, sort_keys=True).encode()})
    out = pa.BufferOutputStream()
    pq.write_table(table, out, compression="zstd", compression_level=19, use_dictionary=False,
                   write_statistics=False)
    atomic_write_bytes(path, out.getvalue().to_pybytes())


def _raw_table(path: Path, doc: dict, col: Mapping[str, np.ndarray]) -> pd.DataFrame:
    if doc.get("format") != "twsbr.raw-telemetry":
        raise LogFormatError(f"{path}: not a twsbr raw telemetry table")
    if doc.get("version", 1) > 1:
        raise LogFormatError(f"{path}: raw telemetry table version {doc.get('version')} is newer than this twsbr")
    cal = Calibration.from_dict(doc.get("calibration", {}))
    df, resets = raw_to_canonical(col, cal)
    df.attrs.update({k: v for k, v in doc.items() if k not in ("format", "version")})
    df.attrs.update({"rate": float(cal.loop_hz), "calibration": cal.to_dict(), "resets": resets, "missing": [],
                     "notes": list(doc.get("notes", []))})
    return df


def _load_raw_parquet(path: Path, doc: dict) -> pd.DataFrame:
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    return _raw_table(path, doc, {k: table.column(k).to_numpy().astype(np.int64) for k in RAW_TELEMETRY})


# ---------------------------------------------------------------------------
# CSV and column mapping
# ---------------------------------------------------------------------------


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _read_text(path: Path) -> str:
    try:
        if path.suffix.lower() == ".gz":
            with gzip.open(path, "rb") as fh:
                data = fh.read()
        else:
            data = path.read_bytes()
    except (OSError, EOFError, gzip.BadGzipFile) as exc:
        raise LogFormatError(f"{path}: cannot read ({exc})") from None
    return data.decode("utf-8-sig", errors="replace")


#: First-line marker of a raw telemetry CSV written by :func:`save_raw_telemetry`.
RAW_CSV_MARKER = "# twsbr.raw-telemetry "


def _read_csv(path: Path, text: str | None = None) -> tuple[pd.DataFrame, list[str]]:
    """Read a CSV robustly: delimiter sniffing, one-field quoted lines, headers that do not fit."""
    notes: list[str] = []
    if text is None:
        text = _read_text(path)
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise LogFormatError(f"{path}: empty CSV file")
    # Lines that are one quoted field holding the whole record: "a,b,c".
    sample = lines[1:201] if len(lines) > 1 else lines
    quoted = [ln.strip() for ln in sample]
    if all(len(q) >= 2 and q[0] == '"' and q[-1] == '"' and q.count('"') == 2 for q in quoted):
        lines = [ln.strip()[1:-1] if ln.strip().startswith('"') and ln.strip().endswith('"') else ln.strip()
                 for ln in lines]
        notes.append("every record is one quoted field; unquoted it")
    try:
        dialect = csv.Sniffer().sniff("\n".join(lines[1:21] or lines[:1]), delimiters=",;\t| ")
        delim = dialect.delimiter
    except csv.Error:
        delim = ","
    rows = list(csv.reader(lines, delimiter=delim, skipinitialspace=True))
    width = max((len(r) for r in rows[1:201]), default=len(rows[0]))
    first = rows[0]
    header_like = not all(_is_number(c) for c in first if c.strip()) and len(first) > 0
    numeric_first = sum(_is_number(c) for c in first)
    if header_like and len(first) == width and numeric_first == 0:
        names = [c.strip() for c in first]
        body = rows[1:]
    elif header_like and len(first) != width and numeric_first == 0:
        notes.append(f"header {','.join(first)!r} has {len(first)} field(s) but the data has {width}: ignored it")
        names = [str(i) for i in range(width)]
        body = rows[1:]
    else:
        names = [str(i) for i in range(width)]
        body = rows
        notes.append("no header line: columns are numbered from 0")
    bad = [i for i, r in enumerate(body) if len(r) != width]
    if bad:
        notes.append(f"{len(bad)} line(s) with a different number of fields dropped")
        body = [r for r in body if len(r) == width]
    df = pd.DataFrame(body, columns=names)
    for c in df.columns:
        conv = pd.to_numeric(df[c].str.strip(), errors="coerce")
        if conv.notna().sum() >= 0.9 * max(1, df[c].str.strip().ne("").sum()):
            df[c] = conv
        else:
            df[c] = df[c].str.strip()
    return df, notes


def _resolve(raw: pd.DataFrame, spec: str, what: str) -> str:
    if spec in raw.columns:
        return spec
    lower = {str(c).lower(): c for c in raw.columns}
    if spec.lower() in lower:
        return lower[spec.lower()]
    if spec.lstrip("-").isdigit():
        i = int(spec)
        if 0 <= i < len(raw.columns):
            return raw.columns[i]
    raise LogFormatError(f"column {spec!r} (for {what}) not in the log; columns are: "
                         + ", ".join(map(str, raw.columns)))


def _fall_values(col: pd.Series) -> np.ndarray:
    if col.dtype.kind in "biuf":
        return (col.fillna(0).to_numpy(dtype=float) != 0).astype(float)
    words = col.astype(str).str.strip().str.lower()
    unknown = sorted(set(words) - _TRUE_WORDS - _FALSE_WORDS)
    if unknown:
        raise LogFormatError(f"fall column has values {unknown[:5]} that are neither true-like "
                             f"({sorted(_TRUE_WORDS)}) nor false-like")
    return words.isin(_TRUE_WORDS).to_numpy(dtype=float)


def canonical_table(raw: pd.DataFrame, *, columns: Mapping[str, str] | None = None,
                    units: Mapping[str, str] | None = None, rate: float | None = None,
                    notes: list[str] | None = None) -> pd.DataFrame:
    """Map a foreign table to the canonical one (see :func:`load_log` for the options).

    Returns
    -------
    pandas.DataFrame
        Canonical columns first (NaN when absent, listed in ``attrs["missing"]``), then raw ones.
    """
    notes = list(notes or [])
    columns = dict(columns or {})
    units = dict(units or {})
    known = set(CANONICAL) | set(RAW_COLUMNS) | {"dt", "segment"}
    for k in columns:
        if k not in known:
            raise ParameterError(f"--columns: unknown target {k!r}; expected one of {', '.join(sorted(known))}")
    for k, unit in units.items():
        if k not in UNITS:
            raise ParameterError(f"--units: cannot convert {k!r}; units apply to {', '.join(UNITS)}")
        if unit.lower() not in UNITS[k]:
            raise ParameterError(f"--units: unknown unit {unit!r} for {k}; expected {', '.join(UNITS[k])}")
    src: dict[str, str] = {k: _resolve(raw, str(v), k) for k, v in columns.items()}
    used = set(src.values())
    lower = {str(c).strip().lower(): c for c in raw.columns}
    for name, aliases in ALIASES.items():
        if name in src:
            continue
        for a in aliases:
            c = lower.get(a)
            if c is not None and c not in used:
                src[name] = c
                used.add(c)
                if str(c) != name:
                    notes.append(f"column {c!r} read as {name}")
                break
    for name in RAW_COLUMNS:
        if name not in src and name in lower and lower[name] not in used:
            src[name] = lower[name]
            used.add(lower[name])
    if not any(k in src for k in ("theta", "u", "omega", "x")):
        raise LogFormatError("no known column (theta, u, omega, x) in the log; map them with --columns, e.g. "
                             "--columns theta=angle,u=pwm; columns are: " + ", ".join(map(str, raw.columns)))

    def numeric(name: str) -> np.ndarray:
        col = raw[src[name]]
        if col.dtype.kind not in "biuf":
            conv = pd.to_numeric(col, errors="coerce")
            if conv.isna().all():
                raise LogFormatError(f"column {src[name]!r} (for {name}) is not numeric")
            col = conv
        return col.to_numpy(dtype=float)

    n = len(raw)
    out: dict[str, np.ndarray] = {}
    # Time.
    if rate is not None:
        t = np.arange(n) / float(rate)
        if "t" in src:
            notes.append(f"--rate {rate:g} given: time column {src['t']!r} ignored")
    elif "t" in src:
        t = numeric("t")
        if "t" in units:
            t = t * UNITS["t"][units["t"].lower()]
        else:
            d = np.diff(t[np.isfinite(t)])
            med = float(np.median(d[d > 0])) if (d > 0).any() else 0.0
            if med >= 1.0 and np.allclose(t[np.isfinite(t)] % 1, 0):
                scale = 1e-3 if med < 100 else 1e-6
                t = t * scale
                notes.append(f"time column {src['t']!r} has integer steps of {med:g}: read as "
                             f"{'ms' if scale == 1e-3 else 'us'} (pass --units t=s to override)")
        finite = np.isfinite(t)
        if finite.any():
            t = t - t[finite][0]
    elif "dt" in src:
        dt = numeric("dt")
        t = np.concatenate(([0.0], np.cumsum(dt[:-1])))
        notes.append(f"no time column: time integrated from {src['dt']!r} (dropped samples are invisible)")
    else:
        raise LogFormatError("the log has no time column: pass --rate HZ (or map one with --columns t=NAME)")
    out["t"] = t
    missing = []
    for name in CANONICAL[1:]:
        if name not in src:
            out[name] = np.full(n, np.nan)
            missing.append(name)
            continue
        vals = numeric(name)
        if name in units:
            vals = vals * UNITS[name][units[name].lower()]
        out[name] = vals
    # Unit guesses for what was not given.
    if "theta" in src and "theta" not in units:
        th = out["theta"]
        if np.isfinite(th).any() and np.nanmax(np.abs(th)) > 2 * math.pi + 0.5:
            out["theta"] = th * (math.pi / 180)
            notes.append(f"theta reaches {np.nanmax(np.abs(th)):.3g}: read as degrees (pass --units theta=rad "
                         "to override)")
            if "omega" in src and "omega" not in units:
                out["omega"] = out["omega"] * (math.pi / 180)
                notes.append("omega read as deg/s along with theta (pass --units omega=rad/s to override)")
    for name in RAW_COLUMNS:
        if name in src:
            out[name] = _fall_values(raw[src[name]]) if name == "fall" else numeric(name)
    df = pd.DataFrame(out)
    for name in ("seq", "flags", "enc_l", "enc_r", "acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z",
                 "pwm_l", "pwm_r"):
        if name in df and np.isfinite(df[name]).all():
            df[name] = df[name].astype(np.int64)
    segments = []
    if "segment" in src:
        seg = raw[src["segment"]].astype(str).to_numpy()
        change = np.flatnonzero(seg[1:] != seg[:-1]) + 1
        segments = [float(t[i]) for i in change]
        if segments:
            notes.append(f"{len(segments) + 1} concatenated runs (column {src['segment']!r})")
    df.attrs.update({
        "rate": float(rate) if rate is not None else float("nan"),
        "columns": {k: str(v) for k, v in src.items()},
        "units": units,
        "missing": missing,
        "breaks": segments,
        "notes": notes,
    })
    return df


def save_log(df: pd.DataFrame, path) -> str:
    """Write a log table as CSV or Parquet (by extension), atomically; returns the format.

    Raises
    ------
    LogFormatError
        For another extension.
    """
    from twsbr.files import atomic_write_bytes

    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".csv":
        atomic_write_bytes(path, df.to_csv(index=False, float_format="%.9g").encode())
        return "csv"
    if ext in (".parquet", ".pq"):
        buf = io.BytesIO()
        clean = df.copy()
        clean.attrs = json.loads(json.dumps(df.attrs, default=str))
        try:
            clean.to_parquet(buf, index=False)
        except ImportError as exc:
            raise LogFormatError(f"writing Parquet needs pyarrow ({exc})") from None
        atomic_write_bytes(path, buf.getvalue())
        return "parquet"
    raise LogFormatError(f"{path}: unknown output format {ext or '(no extension)'!r}; expected .csv or .parquet")
