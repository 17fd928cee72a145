"""Helpers shared by the subcommands: JSON output, user-facing errors, option parsing at the boundary.

Units are converted here, where the command line meets the core: options
are in the units their names or metavars say (mm, deg, N ...), the core
takes SI.  A bad option value raises :class:`~hipfrac_core.errors.InputError`
(or another :class:`~hipfrac_core.errors.HipfracError`) with one line naming
the option, what was expected and what was given; :func:`hipfrac_core.cli.main`
turns it into exit code 2.  Nothing here imports the numerical core at
module level, so ``hipfrac --help`` stays fast.
"""
from __future__ import annotations

import argparse
import json
import math
import re
import sys
from typing import Any

from hipfrac_core.errors import ImageError, InputError

__all__ = ["emit_json", "fail", "with_cli_hint", "os_error_message", "parse_floats", "parse_head_circle",
           "positive_number", "non_negative_number", "stt_option_m", "mm_option_m", "load_cli_image",
           "add_output_options", "add_key_file_option"]


def emit_json(obj: Any) -> None:
    """Print exactly one JSON object on stdout."""
    from hipfrac_core.io_utils import to_jsonable  # numpy: not needed to build the parser

    sys.stdout.write(json.dumps(to_jsonable(obj), indent=2, sort_keys=False) + "\n")
    sys.stdout.flush()


def with_cli_hint(message: str) -> str:
    """``message`` with the command-line options that answer it, where the core's words name none.

    The core says what to give in words (the GUI and the report show that);
    only here is it known that the answer is a flag.
    """
    from hipfrac_core.femur.calibration import NOT_CALIBRATED  # only on a refusal: --help stays light

    if NOT_CALIBRATED in message:
        return message + " (on the command line: --neck-abmd G_PER_CM2 or --calibration SLOPE,INTERCEPT)"
    return message


def fail(message: str, *, as_json: bool = False, code: int = 2) -> int:
    """Report a user error: one line on stderr, and with ``as_json`` also ``{"ok": false, "error": ...}`` on stdout.

    Returns ``code`` (the exit code).  The message gains its command-line
    options (:func:`with_cli_hint`).
    """
    message = with_cli_hint(message)
    if as_json:
        emit_json({"ok": False, "error": message})
    print(f"hipfrac: error: {message}", file=sys.stderr)
    return code


def os_error_message(e: OSError) -> str:
    """One line for an OSError about a user's file: the file and the system's reason, no errno noise.

    >>> os_error_message(FileNotFoundError(2, "No such file or directory", "scan.dcm"))
    "'scan.dcm': No such file or directory"
    """
    if e.filename is not None and e.strerror:
        return f"{str(e.filename)!r}: {e.strerror}"
    return str(e) or type(e).__name__


# ------------------------------------------------------------------ option values
def _finite(text: str) -> float | None:
    try:
        v = float(text)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def positive_number(unit: str):
    """An argparse ``type``: a finite number > 0 in ``unit`` (refused with one line otherwise).

    >>> positive_number("mm")("0.5")
    0.5
    >>> positive_number("mm")("-1")
    Traceback (most recent call last):
    ...
    argparse.ArgumentTypeError: expected a number > 0 (mm), got '-1'
    """
    def parse(text: str) -> float:
        v = _finite(text)
        if v is None or v <= 0:
            raise argparse.ArgumentTypeError(f"expected a number > 0 ({unit}), got {text!r}")
        return v

    parse.__name__ = f"number > 0 ({unit})"  # what argparse names in its own messages
    return parse


def non_negative_number(unit: str):
    """An argparse ``type``: a finite number >= 0 in ``unit``.

    >>> non_negative_number("N")("0")
    0.0
    """
    def parse(text: str) -> float:
        v = _finite(text)
        if v is None or v < 0:
            raise argparse.ArgumentTypeError(f"expected a number >= 0 ({unit}), got {text!r}")
        return v

    parse.__name__ = f"number >= 0 ({unit})"
    return parse


def parse_floats(text: str, n: int, option: str) -> tuple[float, ...]:
    """``n`` comma-separated finite numbers from an option value.

    >>> parse_floats("1, 2.5", 2, "--calibration")
    (1.0, 2.5)
    >>> parse_floats("x", 2, "--calibration")
    Traceback (most recent call last):
    ...
    hipfrac_core.errors.InputError: --calibration must be 2 comma-separated numbers, got 'x'
    """
    parsed = [_finite(p.strip()) for p in str(text).split(",")]
    vals = tuple(v for v in parsed if v is not None)
    if len(parsed) != n or len(vals) != n:
        raise InputError(f"{option} must be {n} comma-separated numbers, got {text!r}")
    return vals


def parse_head_circle(text: str) -> tuple[float, float, float]:
    """``--head-circle X,Y,R`` (pixels) -> (x, y, r); three finite numbers with R > 0.

    The one parser of this option (``assess``, ``fe`` and ``segment`` use it).

    >>> parse_head_circle("120.5,88,45")
    (120.5, 88.0, 45.0)
    >>> parse_head_circle("120,88,0")
    Traceback (most recent call last):
    ...
    hipfrac_core.errors.InputError: --head-circle expects X,Y,R in pixels (three numbers, R > 0), got '120,88,0'
    """
    parsed = [_finite(p.strip()) for p in str(text).split(",")]
    vals = [v for v in parsed if v is not None]
    if len(parsed) != 3 or len(vals) != 3 or vals[2] <= 0:
        raise InputError(f"--head-circle expects X,Y,R in pixels (three numbers, R > 0), got {text!r}")
    return vals[0], vals[1], vals[2]


def stt_option_m(value_mm: float | None, option: str = "--stt") -> float | None:
    """``--stt`` (mm) in m, or None; the bound is the core's (:data:`hipfrac_core.body.route.STT_RANGE_M`).

    Below 2 mm the value was almost certainly given in metres or cm, so it is
    refused rather than read as a film of soft tissue.
    """
    if value_mm is None:
        return None
    from hipfrac_core.body.route import check_stt_m

    return check_stt_m(value_mm * 1e-3, what=f"{option} (trochanteric soft-tissue thickness)")


def mm_option_m(value_mm: float | None) -> float | None:
    """An option given in mm, in m (None stays None)."""
    return None if value_mm is None else value_mm * 1e-3


# ------------------------------------------------------------------ images
_SPACING_KEYWORD = re.compile(r"\bspacing_mm\b=?")


def load_cli_image(path, *, scan_type: str, spacing_mm: float | None = None, side: str | None = None,
                   role: str | None = None, spacing_option: str = "--spacing-mm"):
    """:func:`hipfrac_core.imaging.load_image` with its refusals worded for the command line.

    The loader's messages name its keyword ``spacing_mm=``; here they name
    the option that sets it (``spacing_option``) and, with ``role`` (e.g.
    ``"hip image"``), which of the command's images is meant.
    """
    from hipfrac_core.imaging import load_image

    try:
        return load_image(path, spacing_mm=spacing_mm, scan_type=scan_type, side=side)
    except ImageError as e:
        msg = _SPACING_KEYWORD.sub(spacing_option, str(e))
        raise ImageError(f"{role}: {msg}" if role else msg) from e


# ------------------------------------------------------------------ shared option groups
def add_key_file_option(p) -> None:
    """``--key-file``, beside every ``--db``: the case store's pseudonymisation key (:mod:`hipfrac_core.store.keys`)."""
    p.add_argument("--key-file", default=None, metavar="FILE",
                   help="the case store's pseudonymisation key file (mode 0600; never inside the database); "
                        "default $HIPFRAC_KEY_FILE, else the store's key in ~/.config/hipfrac/keys/ (a new "
                        "store writes its key there)")


def add_output_options(p) -> None:
    """The output options every phantom kind shares (--out, --png, --truth, --json)."""
    p.add_argument("--out", required=True, metavar="FILE.dcm", help="DICOM file to write")
    p.add_argument("--png", metavar="FILE.png", help="also write a 16-bit PNG")
    p.add_argument("--truth", metavar="FILE.json", help="also write the ground truth as JSON")
    p.add_argument("--json", action="store_true", help="print one JSON object (paths and truth) on stdout")
