"""What hipapp's model tells the user: plain words, refusals, bugs, and one step's outcome.

Every result the model publishes is a :class:`StepOutcome` that carries the
case hash of the inputs it was computed from (``case_hash``); a view shows a
value only when that hash is the current case's (:data:`COMPUTING` otherwise).
"""
from __future__ import annotations

import dataclasses
import logging
import re
import time
import types
from typing import Any, Callable

from hipfrac_core.body.fall import THESIS_INITIAL_CONDITIONS
from hipfrac_core.errors import HipfracError, InputError
from hipfrac_core.units import format_sizes

__all__ = ["MAX_UPLOAD_BYTES", "MAX_RECORDING_BYTES", "checked_upload", "oversize_text", "STEPS", "THESIS_FALL_DEFAULTS", "INTERNAL_ERROR",
           "IMAGE_KINDS", "COMPUTING", "plain_words", "refusal_text", "internal_error", "StepOutcome",
           "run_step", "needs"]

log = logging.getLogger("hipapp")

#: Largest accepted upload (a DXA export is a few MiB; 64 MiB leaves room for
#: uncompressed whole-body DICOM while refusing accidental huge files).
MAX_UPLOAD_BYTES = 64 * 1024 * 1024

#: Largest accepted torque recording: a 200 frames/s marker CSV of a 2 s
#: fall is ~50 kB, so 8 MiB refuses a wrong file without limiting real ones.
MAX_RECORDING_BYTES = 8 * 1024 * 1024


def oversize_text(size: int, name: str, label: str, limit: int) -> str:
    """The line for an uploaded file over the limit, the size and the limit in one unit (binary, as the CLI's).

    >>> oversize_text(100 * 2**20, "big.dcm", "Hip DXA", MAX_UPLOAD_BYTES)
    "the Hip DXA file 'big.dcm' is 100.0 MiB; the limit is 64.0 MiB"
    """
    got, most = format_sizes(size, limit)
    return f"the {label} file {name!r} is {got}; the limit is {most}"


def checked_upload(data: bytes | None, name: str, label: str, limit: int) -> bytes:
    """``data`` of the uploaded ``label`` file ``name`` as bytes, refused when empty or over ``limit`` bytes."""
    if data is None or len(data) == 0:
        raise InputError(f"the {label} file {name!r} is empty")
    if len(data) > limit:
        raise InputError(oversize_text(len(data), name, label, limit))
    return bytes(data)

STEPS = ("patient", "contour", "fall", "animation", "stress", "report")

#: Initial conditions of thesis Section 4.2 (deg, deg/s): a read-only view
#: of the core's one copy, ``hipfrac_core.body.fall.THESIS_INITIAL_CONDITIONS``.
THESIS_FALL_DEFAULTS = types.MappingProxyType(THESIS_INITIAL_CONDITIONS)

#: How a step (or a view) names an exception that is not a refusal of input.
INTERNAL_ERROR = "internal error in hipfrac (a bug, please report it)"

#: Image kinds, with the words the user sees.
IMAGE_KINDS = {"hip": "Hip DXA", "whole_body": "Whole-body DXA"}

#: What a view shows instead of a result that belongs to other inputs than the current case's.
COMPUTING = "computing for this patient…"

_CLASS_PREFIX = re.compile(r"\b[A-Z][A-Za-z]*(?:Error|Exception|Warning)\s*:\s*")


def plain_words(text: str) -> str:
    """A message without Python exception class names (the GUI shows words, not classes).

    >>> plain_words("the body is invalid: BodyParameterError: shank length 0.0 m must be > 0")
    'the body is invalid: shank length 0.0 m must be > 0'
    """
    return _CLASS_PREFIX.sub("", str(text))


def refusal_text(exc: BaseException) -> str:
    """The one line a user sees for a refused input (a HipfracError's message; an OSError in words)."""
    if isinstance(exc, OSError) and exc.strerror:
        return f"{exc.strerror}: {exc.filename}" if exc.filename else str(exc.strerror)
    return plain_words(str(exc))


def internal_error(exc: BaseException, *, during: str) -> str:
    """Log the traceback of a bug and return the line the GUI shows for it (the class name is in the log only).

    >>> internal_error(ZeroDivisionError("division by zero"), during="a doctest")
    'internal error in hipfrac (a bug, please report it): division by zero (details in the server log)'
    """
    log.error("hipapp: %s while %s", INTERNAL_ERROR, during, exc_info=(type(exc), exc, exc.__traceback__))
    return f"{INTERNAL_ERROR}: {plain_words(str(exc)) or 'no message'} (details in the server log)"


@dataclasses.dataclass(frozen=True)
class StepOutcome:
    """What one step produced for one case: a value, or a plain-words reason it did not.

    ``case_hash`` names the inputs it was computed from (None: no case yet).
    ``internal`` is True when the reason is a bug in hipfrac (not the input).
    A step may keep a value with a message (a body stage whose fall failed).
    """

    value: Any = None
    message: str | None = None
    seconds: float = 0.0
    internal: bool = False
    case_hash: str | None = None

    @property
    def ok(self) -> bool:
        return self.value is not None and self.message is None


def run_step(compute: Callable[[], Any], step: str, case_hash: str | None) -> StepOutcome:
    """Run one step: a refused input gives its one line, anything else is a bug (logged)."""
    t0 = time.perf_counter()
    try:
        value = compute()
    except (HipfracError, OSError) as exc:
        return StepOutcome(None, refusal_text(exc), time.perf_counter() - t0, case_hash=case_hash)
    except Exception as exc:  # a bug in hipfrac: logged with its traceback, said to be one
        return StepOutcome(None, internal_error(exc, during=f"the {step} step"), time.perf_counter() - t0,
                           internal=True, case_hash=case_hash)
    return StepOutcome(value, None, time.perf_counter() - t0, case_hash=case_hash)


def needs(step: str, outcome: StepOutcome) -> StepOutcome:
    """The outcome of a step that cannot run because ``step`` (an earlier one) did not."""
    if outcome.internal:
        return StepOutcome(None, outcome.message, internal=True, case_hash=outcome.case_hash)
    return StepOutcome(None, f"needs the {step} step: {outcome.message or ''}", case_hash=outcome.case_hash)
