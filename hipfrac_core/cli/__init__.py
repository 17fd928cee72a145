"""The ``hipfrac`` command: thin subcommands over the core.

Each subcommand lives in its own module ``hipfrac_core.cli.<name>`` and
exposes ``register(subparsers)``, which adds its parser and sets
``func(args) -> int``.  Subcommands that compute something accept
``--json`` and then print exactly one JSON object on stdout (progress and
logs go to stderr).  The subcommand modules import the numerical core
inside ``run()``, so building the parser (and ``hipfrac --help``) is fast.

Exit codes, the same for every subcommand (:func:`main` enforces them):

* 0 -- done;
* 1 -- the computation ran but did not succeed (a failed segmentation or
  assessment step, reported with its reason), or an internal error: a bug
  in hipfrac, printed with its traceback and a line asking to report it;
* 2 -- the input was refused (a :class:`~hipfrac_core.errors.HipfracError`,
  an unreadable or unwritable file, a bad option): one line
  ``hipfrac: error: ...`` on stderr saying what was expected and what was
  given, and under ``--json`` one ``{"ok": false, "error": ...}`` object on
  stdout.  No traceback: the input was wrong, not the program.
"""
from __future__ import annotations

import argparse
import sys
import traceback

from hipfrac_core._version import __version__
from hipfrac_core.cli import assess, body, cohort, demo, fall, fe, history, pacs, phantom, qa, segment
from hipfrac_core.cli.common import emit_json, fail, os_error_message
from hipfrac_core.errors import HipfracError

__all__ = ["main", "build_parser", "SUBCOMMANDS"]

#: Subcommand modules, in the order ``hipfrac --help`` lists them.
SUBCOMMANDS = (fall, body, phantom, segment, fe, assess, demo, cohort, qa, history, pacs)

#: Last line of an internal error (after the traceback).
BUG_LINE = ("hipfrac: internal error: this is a bug in hipfrac, not a problem with your input; please report it "
            "with the traceback above")


class UsageError(Exception):
    """A command line argparse cannot parse (unknown option, missing value, value of the wrong type)."""


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad command line is a one-line refusal like any other (see :func:`main`)."""

    def error(self, message):  # argparse's hook; its default prints the usage block and exits
        raise UsageError(f"{message} (see `{self.prog} --help`)")


class _Swallow:
    """Stands in for the parser of a subcommand that was not asked for: takes any call, builds nothing."""

    def __call__(self, *args, **kwargs):
        return self

    def __getattr__(self, name):
        return self


class _OnlySubparsers:
    """``add_subparsers()``'s action as the subcommand modules see it, when only ``command`` is built.

    Every subcommand still gets its entry (name, aliases, help line), so that
    ``hipfrac --help`` and argparse's "invalid choice" list them exactly as
    before; only ``command``'s own parser gets its arguments and nested
    subcommands, the others' ``register`` calls go to :class:`_Swallow`.
    """

    def __init__(self, sub, command: str | None):
        self._sub, self._command = sub, command

    def add_parser(self, name, **kwargs):
        real = self._sub.add_parser(name, **kwargs)
        if self._command in (name, *kwargs.get("aliases", ())):
            return real
        return _Swallow()


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``hipfrac`` parser: every subcommand (default), or only ``command``'s in full.

    ``command`` (the first word of a command line, see :func:`main`): the
    other subcommands are listed by name and help line only, which is all
    ``hipfrac --help`` and a parse of ``command``'s line read of them; the
    outputs are the same as the full parser's (tests/test_cli_lazy_parser.py).
    ``""``: none in full (``hipfrac --help``).
    """
    parser = _Parser(
        prog="hipfrac",
        description="Two-level subject-specific hip fracture risk from DXA "
        "(sideways-fall dynamics + 2D DXA finite elements).",
    )
    parser.add_argument("--version", action="version", version=f"hipfrac {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")  # subparsers are _Parser too
    target = sub if command is None else _OnlySubparsers(sub, command)
    for mod in SUBCOMMANDS:
        mod.register(target)
    return parser


def _command_word(argv: list[str]) -> str:
    """The subcommand a command line asks for: its first word that is not an option ("" if none).

    The top-level options (``-h``, ``--version``) take no value, so the
    first other word is the subcommand (or a wrong one, which argparse refuses
    by the list of names every build has).
    """
    return next((a for a in argv if not a.startswith("-")), "")


#: Subcommands that end their process as soon as they are done (:func:`_end_process`) when run as the program.
ENDS_PROCESS = ("assess",)


def _end_process(code: int) -> None:
    """Run the exit handlers, flush stdout/stderr and end the process now, without the interpreter's teardown.

    After ``hipfrac assess`` the interpreter would free about 1,000 modules,
    the images and the FE model one object at a time: 0.12 s on 2 cores
    that a user waits for and nothing needs (every file is published and
    closed, every store connection closed by then).  The ``atexit``
    handlers (logging's flush among them) still run.
    """
    import atexit
    import os

    try:
        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(code)


def main(argv: list[str] | None = None) -> int:
    """Run ``hipfrac`` with ``argv`` (default ``sys.argv[1:]``); returns the exit code (see module doc).

    Without ``argv`` (the program itself: the console script, ``python -m
    hipfrac_core.cli``) a subcommand of :data:`ENDS_PROCESS` ends the
    process when it is done (:func:`_end_process`) instead of returning.
    """
    as_program = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    code = _run(argv)
    if as_program and _command_word(argv) in ENDS_PROCESS:
        _end_process(code)
    return code


def _run(argv: list[str]) -> int:
    """:func:`main`'s work: parse ``argv``, run the subcommand, map errors to exit codes."""
    parser = build_parser(_command_word(argv))  # only the asked-for subcommand's parser is built
    try:
        args = parser.parse_args(argv)
    except UsageError as e:
        return fail(str(e), as_json="--json" in argv)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    as_json = bool(getattr(args, "json", False))
    try:
        return int(args.func(args) or 0)
    except HipfracError as e:
        return fail(str(e), as_json=as_json)
    except OSError as e:  # a user's file that cannot be read or written
        return fail(os_error_message(e), as_json=as_json)
    except KeyboardInterrupt:
        print("hipfrac: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # anything else is a bug and must look like one
        traceback.print_exc()
        if as_json:  # keep the one-JSON-object promise for scripts
            emit_json({"ok": False, "error": f"internal error (a bug in hipfrac): {type(e).__name__}: {e}",
                       "internal_error": True})
        print(BUG_LINE, file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
