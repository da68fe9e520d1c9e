"""Versioned JSON files that flow between the commands.

Every file a command writes (``model.json``, ``controller.json``,
``lut.json``, ...) is a JSON object with two header keys::

    {"format": "twsbr.model", "version": 1, ...payload...}

so that each command can refuse a file of the wrong kind, or one written by
a newer version of twsbr, with a clear message. Writes are atomic: a
temporary file in the same folder is renamed over the target, so an
interrupted command never leaves a half-written file.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, Mapping

from twsbr.errors import FileFormatError

__all__ = ["FORMAT_VERSIONS", "write_json", "read_json", "atomic_write_bytes", "atomic_write_text"]

#: Current format version of each kind of file. A reader accepts versions up
#: to and including this one.
FORMAT_VERSIONS = {
    "twsbr.model": 1,
    "twsbr.controller": 1,
    "twsbr.lut": 1,
    "twsbr.robot": 1,
    "twsbr.tune": 1,
    "twsbr.demo": 1,
}

_KIND_NAMES = {
    "twsbr.model": "a model file (from `twsbr identify`)",
    "twsbr.controller": "a controller file (from `twsbr fuzzy new` or `twsbr tune`)",
    "twsbr.lut": "a lookup-table file (from `twsbr lut`)",
    "twsbr.robot": "a robot file",
    "twsbr.tune": "a tuning result",
    "twsbr.demo": "a demo summary",
}


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def write_json(path: str | os.PathLike, kind: str, payload: Mapping[str, Any]) -> None:
    """Write a versioned JSON file of the given ``kind`` atomically.

    Parameters
    ----------
    path : path-like
        Target file.
    kind : str
        One of :data:`FORMAT_VERSIONS`, e.g. ``"twsbr.model"``.
    payload : mapping
        JSON-serialisable content; must not use the keys ``format`` or ``version``.
    """
    if kind not in FORMAT_VERSIONS:
        raise ValueError(f"unknown file kind {kind!r}")
    doc = {"format": kind, "version": FORMAT_VERSIONS[kind]}
    for key, value in payload.items():
        if key in doc:
            raise ValueError(f"payload may not use the header key {key!r}")
        doc[key] = value
    atomic_write_text(path, json.dumps(doc, indent=1, sort_keys=False) + "\n")


def read_json(path: str | os.PathLike, kind: str) -> dict:
    """Read a versioned JSON file and check that it is of the expected kind.

    Returns
    -------
    dict
        The payload, without the ``format`` and ``version`` header keys.

    Raises
    ------
    FileFormatError
        If the file is missing, not JSON, of another kind, or from a newer version.
    """
    path = Path(path)
    want = _KIND_NAMES.get(kind, kind)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileFormatError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FileFormatError(f"{path}: cannot read ({exc})") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FileFormatError(f"{path}: not a JSON file ({exc.msg} at line {exc.lineno}); expected {want}") from None
    if not isinstance(doc, dict) or "format" not in doc:
        raise FileFormatError(f"{path}: not a twsbr file; expected {want}")
    got = doc.get("format")
    if got != kind:
        got_name = _KIND_NAMES.get(got, repr(got))
        raise FileFormatError(f"{path}: this is {got_name}, but {want} is needed here")
    version = doc.get("version")
    if not isinstance(version, int) or version < 1:
        raise FileFormatError(f"{path}: invalid format version {version!r}")
    if version > FORMAT_VERSIONS[kind]:
        raise FileFormatError(
            f"{path}: written by a newer twsbr (format version {version}, this one reads up to "
            f"{FORMAT_VERSIONS[kind]}); upgrade twsbr"
        )
    return {k: v for k, v in doc.items() if k not in ("format", "version")}
