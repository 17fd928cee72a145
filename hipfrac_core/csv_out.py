"""The one CSV writer: every CSV file hipfrac writes goes through :func:`csv_bytes` (issue 21).

A CSV file hipfrac writes is opened in spreadsheets, where a cell that
starts with ``=``, ``+``, ``-`` or ``@`` runs as a formula (OWASP "CSV
injection"): a reviewer's comment, a manifest's patient ID or an error text
quoting a file name must not.  So every *text* cell is

* quoted (``csv.QUOTE_NONNUMERIC``: a reader sees text as text);
* flattened: a bare CR or LF inside it becomes a space, so no reader (some
  split rows on a bare CR) sees a new row -- or a new cell start -- there;
* neutralised: when it starts with a formula character -- ``= + - @``, a
  tab or a CR, also after leading whitespace and in the full-width and
  small forms (``＝ ＋ － ＠``, ``﹦ ﹢ ﹣ ﹫``) that some spreadsheets fold to
  ASCII -- it is prefixed with ``'``, which spreadsheets show as text.

Numeric cells (int, float, numpy numbers) stay numbers, unquoted: a negative
number is a number, not a formula, and is never touched.  NaN and missing
values are empty cells (as ``pandas.DataFrame.to_csv`` writes them); bools
are the text ``True``/``False``; dicts and lists are one cell of JSON text.

>>> print(csv_bytes(["who", "value"], [["=1+2", -0.5], [" @x", None], ["a\\nb", 3]]).decode(), end="")
"who","value"
"'=1+2",-0.5
"' @x",""
"a b",3
"""
from __future__ import annotations

import csv
import io
import json
import math
import numbers
from typing import Any, Iterable, Mapping, Sequence

__all__ = ["FORMULA_STARTS", "csv_cell", "csv_bytes", "frame_csv_bytes", "text_of_cell"]

#: First characters (after leading whitespace) that make a spreadsheet read a cell as a formula; the
#: full-width (U+FF0B ...) and small (U+FE62 ...) forms because some spreadsheets normalise them to ASCII.
FORMULA_STARTS = frozenset("=+-@\t\r" "\uff1d\uff0b\uff0d\uff20" "\ufe66\ufe62\ufe63\ufe6b")


def _text(value: str) -> str:
    """A text cell flattened to one line and neutralised (see the module docstring)."""
    flat = value.replace("\r\n", " ").replace("\r", " ").replace("\n", " ")
    # a leading tab is itself a formula start (OWASP), so look at the raw first character too
    if flat[:1] in FORMULA_STARTS or flat.lstrip()[:1] in FORMULA_STARTS:
        return "'" + flat
    return flat


def text_of_cell(cell: str) -> str:
    """The text a neutralised cell stands for: the writer's ``'`` before a formula character removed.

    What a reader of hipfrac's own CSV files (a manifest it wrote) applies,
    so that a patient ID such as ``-17`` survives a write and a read.

    >>> text_of_cell("'-17"), text_of_cell("'quoted"), text_of_cell("plain")
    ('-17', "'quoted", 'plain')
    """
    rest = cell[1:]
    if cell[:1] == "'" and (rest[:1] in FORMULA_STARTS or rest.lstrip()[:1] in FORMULA_STARTS):
        return rest
    return cell


def csv_cell(value: Any) -> str | int | float | None:
    """One cell as the writer stores it: a number stays a number, anything else becomes safe text.

    Parameters
    ----------
    value : any
        None / NaN / pandas NA -> None (an empty cell); int/float (numpy
        too, not bool) -> itself; dict/list -> JSON text; anything else ->
        ``str(value)``; text is then flattened and neutralised.

    >>> csv_cell(-2.5), csv_cell("-2.5"), csv_cell("\\uff1dSUM(A1)"), csv_cell(float("nan")), csv_cell(True)
    (-2.5, "'-2.5", "'\\uff1dSUM(A1)", None, 'True')
    """
    if value is None:
        return None
    if isinstance(value, bool) or type(value).__name__ == "bool_":  # a bool is an int to csv; write it as text
        return str(bool(value))
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        f = float(value)
        return None if math.isnan(f) else f
    if type(value).__name__ in ("NAType", "NaTType"):  # pandas' missing values, without importing pandas
        return None
    if isinstance(value, (dict, list, tuple)):
        from hipfrac_core.io_utils import to_jsonable

        return _text(json.dumps(to_jsonable(value), sort_keys=True))
    return _text(value if isinstance(value, str) else str(value))


def csv_bytes(columns: Sequence[str], rows: Iterable[Sequence[Any] | Mapping[str, Any]]) -> bytes:
    """UTF-8 CSV of a header and rows (sequences in column order, or mappings by column name).

    Every cell goes through :func:`csv_cell`; text is quoted, numbers are
    not; lines end with ``\\n``.
    """
    buf = io.StringIO()
    w = csv.writer(buf, quoting=csv.QUOTE_NONNUMERIC, lineterminator="\n")
    w.writerow([csv_cell(str(c)) for c in columns])
    for r in rows:
        cells = [r.get(c) for c in columns] if isinstance(r, Mapping) else list(r)
        w.writerow([csv_cell(v) for v in cells])
    return buf.getvalue().encode("utf-8")


def frame_csv_bytes(df: Any, *, index: bool = False) -> bytes:
    """:func:`csv_bytes` of a ``pandas.DataFrame`` (with ``index``: its index as the first column(s)).

    The layout is ``DataFrame.to_csv``'s: with ``index``, the index levels
    come first, headed by their names (empty for an unnamed index).
    """
    columns = [str(c) for c in df.columns]
    body = df.itertuples(index=False, name=None)
    if not index:
        return csv_bytes(columns, body)
    names = ["" if n is None else str(n) for n in df.index.names]
    keys = (k if isinstance(k, tuple) else (k,) for k in df.index)
    return csv_bytes([*names, *columns], ((*k, *v) for k, v in zip(keys, body)))
