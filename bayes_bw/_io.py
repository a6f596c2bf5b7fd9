"""Atomic file writes: nothing a user ran is left half-written.

Every file bayes_bw writes goes to a temporary file in the destination's
folder and is renamed into place with :func:`os.replace` (atomic on POSIX and
Windows), so an interrupted run leaves either the old file or the new one.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["atomic_path", "write_text_atomic", "dumps_json"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path, suffix: str = ".tmp"):
    """Yield a temporary path next to ``path``; on success move it onto ``path``.

    The file gets the usual mode ``0o666 & ~umask`` (``mkstemp`` creates
    0600). On any exception the temporary file is removed and ``path`` is
    untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_text_atomic(path, text: str) -> Path:
    """Write ``text`` (UTF-8, newlines as given) to ``path`` atomically; return the path."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="") as fh:
        fh.write(text)
    return path


def _finite_or_none(obj):
    """``obj`` with every non-finite float (NaN, inf) replaced by None, recursively."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_or_none(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _finite_or_none(obj.tolist())
    if isinstance(obj, np.generic):
        return _finite_or_none(obj.item())
    return obj


def dumps_json(obj, **kwargs) -> str:
    """``json.dumps`` that always writes valid JSON: NaN and infinities become ``null``.

    Python's ``json`` writes bare ``NaN`` and ``Infinity``, which no other JSON
    reader accepts; every JSON file and ``--json`` output of bayes_bw goes
    through here. numpy scalars and arrays are written as numbers and lists.
    Keyword arguments are passed to :func:`json.dumps` (``allow_nan`` is
    always False, so a non-finite value that slipped through raises).
    """
    kwargs["allow_nan"] = False
    return json.dumps(_finite_or_none(obj), **kwargs)
