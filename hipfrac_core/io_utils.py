"""Safe file output: atomic writes and paths that cannot escape a folder.

Every file hipfrac writes for a user goes through these helpers, so a crash
mid-export never leaves a half-written file and a user-given name never
lands outside the chosen output folder.
"""
from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from hipfrac_core.errors import OutputError, UnsafePathError

__all__ = ["atomic_write_bytes", "atomic_write_text", "safe_join", "to_jsonable", "UnsafePathError", "OutputError",
           "PRIVATE_MODE"]

# mkstemp creates files 0600; a report should get the permissions a plain
# open() would give it, so read the process umask once (os.umask both sets
# and returns it, hence the immediate restore).
_UMASK = os.umask(0o022)
os.umask(_UMASK)




def safe_join(base: str | os.PathLike, name: str | os.PathLike) -> Path:
    """Join ``name`` onto ``base`` and refuse anything that escapes ``base``.

    >>> safe_join("/tmp/out", "report.pdf").as_posix()
    '/tmp/out/report.pdf'
    >>> safe_join("/tmp/out", "../etc/passwd")
    Traceback (most recent call last):
    ...
    hipfrac_core.errors.UnsafePathError: '../etc/passwd' escapes the output folder '/tmp/out'
    """
    base_p = Path(base).resolve()
    if Path(name).is_absolute():
        raise UnsafePathError(f"{str(name)!r} is an absolute path; expected a name inside {str(base_p)!r}")
    target = (base_p / name).resolve()
    if target != base_p and base_p not in target.parents:
        raise UnsafePathError(f"{str(name)!r} escapes the output folder {str(base_p)!r}")
    return target


#: Mode of a file that holds identifiers (a report with them, a cohort's per-patient files): owner only.
PRIVATE_MODE = 0o600


def atomic_write_bytes(path: str | os.PathLike, data: bytes, *, private: bool = False) -> Path:
    """Write ``data`` to ``path`` atomically (temp file in the same folder, fsync, rename).

    Parameters
    ----------
    path : path-like
    data : bytes
    private : bool
        The file holds identifiers (patient IDs, names): mode 0600 (owner
        only) whatever the umask; otherwise what a plain ``open()`` gives.
    """
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    except OSError as e:  # name the file the user asked for, not our temporary one
        raise OutputError(f"cannot write {str(p)!r}: {e.strerror or e}") from None
    try:
        os.chmod(tmp, PRIVATE_MODE if private else 0o666 & ~_UMASK)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException as e:  # any interruption: no temporary file left; only an OSError becomes a refusal
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(e, OSError):
            raise OutputError(f"cannot write {str(p)!r}: {e.strerror or e}") from None
        raise
    return p


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8", *, private: bool = False) -> Path:
    """Text version of :func:`atomic_write_bytes`."""
    return atomic_write_bytes(path, text.encode(encoding), private=private)


def to_jsonable(obj: Any) -> Any:
    """Plain JSON from numpy scalars/arrays, tuples and non-finite floats (NaN/inf -> None).

    >>> to_jsonable({"a": np.float64(1.5), "b": (np.int64(2), float("nan")), "c": np.array([True])})
    {'a': 1.5, 'b': [2, None], 'c': [True]}
    """
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj
