"""The code examples in ``docs/*.md`` run as written.

Conventions (stated in docs/examples.md too):

* every fenced ```` ```python ```` block of a page is executed, in order, in
  one namespace per page, in a temporary working directory;
* every line of a fenced ```` ```bash ```` block that starts with
  ``hipfrac `` is run, all of a page's commands in order in one temporary
  directory (later commands use earlier outputs); it must exit 0, and with
  ``--json`` its stdout must be exactly one JSON object (not
  ``"ok": false``).  The first command of a page runs through the installed
  ``hipfrac`` console script in a subprocess; the others call
  ``hipfrac_core.cli.main`` in-process (same argv, stdout captured at the
  file-descriptor level), which checks the same things without paying the
  interpreter start-up and imports ~15 times (about half the run time);
* a block directly preceded by the line ``<!-- no-test -->`` is skipped
  (used for commands that start a server or open a browser);
* ```` ```text ```` / ```` ```console ```` blocks are output, never run;
* **executed numbers**: a number in the prose followed directly by
  ``<!--= EXPR ; FMT -->`` (an HTML comment, invisible when rendered) is
  checked after the page's python blocks have run: ``format(eval(EXPR), FMT)``
  in the page's namespace must be exactly the number as written (``; FMT``
  optional: ``str``).  A number the code produces cannot then change without
  the text, nor the text without the code (issue 22).

A documented example that needs a module or subcommand that does not exist
fails (the whole tree is built; a skip here would hide a broken doc).
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted((ROOT / "docs").glob("*.md"))
FENCE = re.compile(r"(?P<pre>[^\n]*)\n```(?P<lang>[A-Za-z0-9_+-]*)[^\n]*\n(?P<body>.*?)\n```", re.S)


def code_blocks(text: str) -> list[tuple[str, str, int]]:
    """(language, body, line number) of every fenced block not marked no-test.

    >>> code_blocks("intro\\n```python\\nx = 1\\n```\\n")
    [('python', 'x = 1', 2)]
    >>> code_blocks("<!-- no-test -->\\n```bash\\nhipapp\\n```\\n")
    []
    """
    out = []
    text = "\n" + text
    pos = 0
    while True:
        m = FENCE.search(text, pos)
        if not m:
            break
        pos = m.end()
        if m.group("pre").strip() == "<!-- no-test -->":
            continue
        line = text.count("\n", 0, m.start("lang")) + 0
        out.append((m.group("lang"), m.group("body"), line))
    return out


#: a sign belongs to the number unless it follows a digit or a comment's ">" (then it is a range's dash: 0.37-0.56)
DOC_NUMBER = re.compile(r"(?P<shown>(?<![\d>])[-+\u2212]?\d[\d.,]*)<!--= (?P<expr>.+?)(?: ; (?P<fmt>[^ ]*))? -->")


def doc_numbers(text: str) -> list[tuple[str, str, str, int]]:
    """(number as written, expression, format, line) of every executed number of a page.

    >>> doc_numbers("median 1.16<!--= m ; .2f --> and 3<!--= n --> members")
    [('1.16', 'm', '.2f', 1), ('3', 'n', '', 1)]
    >>> [d[0] for d in doc_numbers("from -5<!--= lo --> to 0.37<!--= a -->-0.56<!--= b -->")]
    ['-5', '0.37', '0.56']
    """
    return [
        (m.group("shown"), m.group("expr"), m.group("fmt") or "", text.count("\n", 0, m.start()) + 1)
        for m in DOC_NUMBER.finditer(text)
    ]


def check_doc_numbers(page_name: str, text: str, ns: dict) -> int:
    """Assert every executed number of ``text`` equals its expression in ``ns``, formatted; returns how many."""
    found = doc_numbers(text)
    for shown, expr, fmt, line in found:
        value = format(eval(expr, ns), fmt)  # noqa: S307 -- the project's own docs
        assert value.replace("-", "\u2212") == shown.replace("-", "\u2212"), (
            f"{page_name}:{line}: the text says {shown}, the code gives {value} ({expr}); update the text"
        )
    return len(found)


def _hipfrac_exe() -> list[str]:
    exe = Path(sys.executable).with_name("hipfrac")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "hipfrac_core.cli"]


def _registered_subcommands() -> set[str]:
    from hipfrac_core.cli import build_parser

    parser = build_parser()
    for action in parser._actions:  # argparse keeps subparsers here
        if hasattr(action, "choices") and isinstance(action.choices, dict):
            return set(action.choices)
    return set()


def _python_blocks(page: Path) -> list[tuple[str, int]]:
    return [(b, ln) for lang, b, ln in code_blocks(page.read_text()) if lang == "python"]


# "doc_page", not "page": a test asking for a fixture named page is a browser test (tests/conftest.py)
@pytest.mark.parametrize("doc_page", [p for p in DOCS if _python_blocks(p)], ids=lambda p: p.name)
def test_python_examples_run(doc_page, tmp_path, monkeypatch):
    blocks = _python_blocks(doc_page)
    monkeypatch.chdir(tmp_path)
    ns: dict = {"__name__": "__docs__"}
    for body, line in blocks:
        exec(compile(body, f"{doc_page.name}:{line}", "exec"), ns)
    check_doc_numbers(doc_page.name, doc_page.read_text(), ns)


def test_an_executed_number_that_went_stale_fails():
    """The check can fail: a number that is not what its expression gives is named with both."""
    ns = {"x": 0.8659}
    assert check_doc_numbers("p.md", "FRI 0.866<!--= x ; .3f -->", ns) == 1
    with pytest.raises(AssertionError, match=r"p.md:1: the text says 0.693, the code gives 0.866"):
        check_doc_numbers("p.md", "FRI 0.693<!--= x ; .3f -->", ns)


def _cli_lines(page: Path) -> list[tuple[str, int]]:
    out = []
    for lang, body, line in code_blocks(page.read_text()):
        if lang not in ("bash", "sh"):
            continue
        for i, ln in enumerate(body.splitlines()):
            if ln.strip().startswith("hipfrac "):
                out.append((ln.strip(), line + 1 + i))
    return out


CLI_PAGES = [p for p in DOCS if _cli_lines(p)]


def _check_output(page, line, cmd, argv, rc, out, err):
    assert rc == 0, f"{page.name}:{line} `{cmd}` failed (exit {rc}):\n{err[-2000:]}"
    if "--json" in argv:
        obj = json.loads(out)  # exactly one JSON object, nothing else on stdout
        assert isinstance(obj, dict) and obj.get("ok", True) is not False, f"{page.name}:{line}: {obj}"


@pytest.mark.slow
@pytest.mark.parametrize("doc_page", CLI_PAGES, ids=lambda p: p.name)
def test_cli_examples_run(doc_page, tmp_path, monkeypatch, capfd):
    """A page's commands run in order in one folder (later ones use earlier outputs)."""
    from hipfrac_core.cli import main

    lines = _cli_lines(doc_page)
    registered = _registered_subcommands()
    missing = sorted(
        {a for cmd, _ in lines for a in shlex.split(cmd)[1:2] if not a.startswith("-") and a not in registered}
    )
    assert not missing, f"{doc_page.name} uses `hipfrac {missing[0]}`, which is not a registered subcommand"
    monkeypatch.delenv("BOKEH_RESOURCES", raising=False)  # offline: inline resources
    monkeypatch.chdir(tmp_path)
    for i, (cmd, line) in enumerate(lines):
        argv = shlex.split(cmd)
        if i == 0:  # the real console script, once per page
            proc = subprocess.run(
                _hipfrac_exe() + argv[1:],
                cwd=tmp_path,
                capture_output=True,
                text=True,
                timeout=600,
                env=dict(os.environ),
            )
            _check_output(doc_page, line, cmd, argv, proc.returncode, proc.stdout, proc.stderr)
            continue
        capfd.readouterr()
        try:
            rc = main(argv[1:])
        except SystemExit as e:  # --help / --version (a bad command line returns 2 instead)
            rc = e.code if isinstance(e.code, int) else 1
        out, err = capfd.readouterr()
        _check_output(doc_page, line, cmd, argv, rc, out, err)
