"""Read a user's JSON file within limits: a regular file, at most 1 MiB, nested at most 32 deep (issue 21).

A path given for a small JSON file (``--fall-prior``) can name anything: a
directory, ``/dev/zero`` (endless), a FIFO (blocks until someone writes), a
100 MB file, or 1 MiB of ``[`` that makes :func:`json.loads` raise
``RecursionError`` -- a crash, not a refusal.  :func:`read_json_file` refuses
each with its real reason before reading it (from ``stat``: "is a
directory", "is not a regular file (a FIFO)") or before parsing it (size,
then depth, found by a scan that stops at the first bracket too deep), as an
:class:`~hipfrac_core.errors.InputError` naming the file.

>>> import tempfile, os
>>> with tempfile.TemporaryDirectory() as d:
...     read_json_file(d, what="fall prior file")
Traceback (most recent call last):
...
hipfrac_core.errors.InputError: fall prior file '...' is a directory; expected a JSON file
>>> json_depth('{"a": [1, {"b": "[[[["}]}')
3
"""
from __future__ import annotations

import json
import os
import re
import stat
from pathlib import Path
from typing import Any

from hipfrac_core.errors import InputError

__all__ = ["MAX_JSON_BYTES", "MAX_JSON_DEPTH", "json_depth", "read_json_file"]

#: Largest JSON input file, bytes (1 MiB; the bundled fall prior is 6 kB).
MAX_JSON_BYTES = 1 << 20
#: Deepest nesting of objects and arrays (the fall prior nests 4 deep; json.loads recurses per level).
MAX_JSON_DEPTH = 32

# a JSON string, escapes included: its brackets are text, not nesting
_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)
_BRACKET = re.compile(r"[\[\]{}]")


def json_depth(text: str, limit: int | None = None) -> int:
    """The deepest nesting of ``text``'s objects and arrays; stops once past ``limit`` (returns ``limit + 1``).

    Text inside strings does not count.  Malformed JSON gives some number;
    the parser says what is wrong with it.
    """
    depth = peak = 0
    for m in _BRACKET.finditer(_STRING.sub('""', text)):
        depth += 1 if m.group() in "[{" else -1
        if depth > peak:
            peak = depth
            if limit is not None and peak > limit:
                return peak
    return peak


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a file"


def _refuse_kind(shown: str, mode: int) -> None:
    if stat.S_ISDIR(mode):
        raise InputError(f"{shown} is a directory; expected a JSON file")
    if not stat.S_ISREG(mode):
        raise InputError(f"{shown} is not a regular file ({_kind(mode)}); expected a JSON file")


def read_json_file(path: str | os.PathLike, *, what: str, max_bytes: int = MAX_JSON_BYTES,
                   max_depth: int = MAX_JSON_DEPTH) -> Any:
    """The JSON value in ``path``, refused with one line unless it is a small, shallow, UTF-8 regular file.

    Parameters
    ----------
    path : path-like
    what : str
        What the file is, for messages ("fall prior file").
    max_bytes : int
        Largest size, bytes.
    max_depth : int
        Deepest nesting of objects/arrays.

    Raises
    ------
    InputError
        Missing, a directory, not a regular file, larger than ``max_bytes``,
        not UTF-8, nested deeper than ``max_depth``, or not JSON.
    """
    p = Path(path)
    shown = f"{what} {str(p)!r}"
    try:
        _refuse_kind(shown, os.stat(p).st_mode)
        # O_NONBLOCK: a FIFO put in its place after the stat must not hang the open; fstat judges what opened
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise InputError(f"{shown} does not exist") from None
    except OSError as e:
        raise InputError(f"{shown} cannot be read: {e.strerror or e}") from None
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fh.fileno())
        _refuse_kind(shown, st.st_mode)
        if st.st_size > max_bytes:
            raise InputError(f"{shown} is {st.st_size} bytes; expected a JSON file of at most {max_bytes} bytes")
        data = fh.read(max_bytes + 1)  # the file may have grown since the fstat
    if len(data) > max_bytes:
        raise InputError(f"{shown} is over {max_bytes} bytes; expected a JSON file of at most {max_bytes} bytes")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputError(f"{shown} is not UTF-8 text ({e.reason} at byte {e.start}); save it as UTF-8 JSON") from None
    if json_depth(text, max_depth) > max_depth:
        raise InputError(f"{shown} nests objects/arrays more than {max_depth} levels deep; expected at most "
                         f"{max_depth}")
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"{shown} is not JSON: {e}") from None
