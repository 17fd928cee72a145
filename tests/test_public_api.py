"""The public face of ``hipfrac_core`` and what importing it (or asking ``hipfrac`` for help) costs.

* every name of ``hipfrac_core.__all__`` resolves lazily to the object its
  module defines, ``dir()`` lists them, an unknown name is an AttributeError;
* the ``TYPE_CHECKING`` block (what type checkers and IDEs read) names the
  same objects as the lazy table, and ``py.typed`` ships;
* **start-up behaviour** (not a timing: ``benchmarks/bench_cli_startup.py``
  measures): in a fresh interpreter, ``import hipfrac_core`` and ``python -m
  hipfrac_core.cli [SUBCOMMAND ...] --help`` import none of the numerical or
  optional stacks (:data:`HEAVY`) and no ``hipfrac_core`` module outside the
  command-line layer -- each subcommand imports its implementation only in
  ``run()``.
"""
from __future__ import annotations

import ast
import importlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import hipfrac_core

ROOT = Path(__file__).resolve().parents[1]
INIT = ROOT / "hipfrac_core" / "__init__.py"

#: Top-level modules none of which ``import hipfrac_core`` or any ``--help`` may import.
HEAVY = ("numpy", "scipy", "matplotlib", "sqlalchemy", "dask", "distributed", "skimage", "pydicom", "panel",
         "bokeh", "holoviews", "sympy", "skfem", "triangle", "PIL", "pandas")

#: hipfrac_core modules a ``--help`` may import: the command-line layer and the (light) error classes.
HELP_MODULES_OK = ("hipfrac_core", "hipfrac_core._version", "hipfrac_core.errors", "hipfrac_core.cli")

PUBLIC = [n for n in hipfrac_core.__all__ if n != "__version__"]


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    return env


def _modules_after(code: str) -> tuple[list[str], str]:
    """Run ``code`` in a fresh interpreter; the modules it left in ``sys.modules`` and its captured output."""
    wrapper = ("import contextlib, io, json, sys\n"
               "buf = io.StringIO()\n"
               "with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):\n"
               "    try:\n"
               + "".join(f"        {line}\n" for line in code.splitlines()) +
               "    except SystemExit as e:\n"
               "        assert e.code in (0, None), (e.code, buf.getvalue())\n"
               "print(json.dumps({'modules': sorted(sys.modules), 'out': buf.getvalue()}))\n")
    p = subprocess.run([sys.executable, "-c", wrapper], capture_output=True, text=True, env=_env(), cwd=ROOT,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout.splitlines()[-1])
    return d["modules"], d["out"]


def _heavy(modules: list[str]) -> list[str]:
    """The :data:`HEAVY` packages among ``modules`` (top-level names only)."""
    return sorted({m.split(".")[0] for m in modules} & set(HEAVY))


# ------------------------------------------------------------------ the face
@pytest.mark.parametrize("name", PUBLIC)
def test_public_name_resolves_to_its_modules_object(name):
    module = hipfrac_core._LAZY[name]
    assert getattr(hipfrac_core, name) is getattr(importlib.import_module(module), name)
    namespace: dict = {}
    exec(f"from hipfrac_core import {name}", namespace)  # the spelling the docs and notebooks use
    assert namespace[name] is getattr(hipfrac_core, name)


def test_the_face_holds_what_the_issue_names():
    wanted = {"Patient", "AssessOptions", "FEOptions", "CaseInputs", "StageGraph", "assess", "run_case", "CaseRun",
              "write_report", "load_image", "HipfracError", "Correction", "demo_patient", "RANGES"}
    assert wanted <= set(hipfrac_core.__all__)
    assert sorted(hipfrac_core.__all__) == sorted({"__version__", *hipfrac_core._LAZY})  # no name twice, none missing


def test_dir_and_unknown_names():
    listed = dir(hipfrac_core)
    assert set(hipfrac_core.__all__) <= set(listed)
    assert {"femur", "body", "store"} <= set(listed)
    assert hipfrac_core.femur.__name__ == "hipfrac_core.femur"  # subpackages are attributes on first use
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        hipfrac_core.no_such_name  # noqa: B018
    assert not hasattr(hipfrac_core, "no_such_name")


def test_type_checking_block_matches_the_lazy_table():
    """What static tools read (the ``if TYPE_CHECKING:`` imports) is what ``__getattr__`` loads."""
    tree = ast.parse(INIT.read_text())
    block = next(n for n in tree.body if isinstance(n, ast.If) and ast.unparse(n.test) == "TYPE_CHECKING")
    typed, subpackages = {}, set()
    for node in block.body:
        assert isinstance(node, ast.ImportFrom), ast.unparse(node)
        for alias in node.names:
            if node.module == "hipfrac_core":
                subpackages.add(alias.name)
            else:
                typed[alias.name] = node.module
    assert subpackages == set(hipfrac_core._SUBPACKAGES)
    assert set(typed) == set(hipfrac_core._LAZY)
    for name, module in typed.items():  # the same object, whichever module the two name
        lazy = getattr(importlib.import_module(hipfrac_core._LAZY[name]), name)
        assert getattr(importlib.import_module(module), name) is lazy, name


def test_py_typed_ships():
    assert (ROOT / "hipfrac_core" / "py.typed").is_file()
    import tomllib

    package_data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "py.typed" in package_data["hipfrac_core"]


# ------------------------------------------------------------------ start-up behaviour
def test_import_hipfrac_core_imports_nothing_heavy():
    modules, _ = _modules_after("import hipfrac_core\nassert 'Patient' in dir(hipfrac_core)")
    assert _heavy(modules) == []
    assert [m for m in modules if m.startswith("hipfrac")] == ["hipfrac_core", "hipfrac_core._version"]


def _help_commands() -> list[tuple[str, ...]]:
    """Every (sub)command path of the parser: (), ("fall",), ("qa", "queue"), ..."""
    import argparse

    from hipfrac_core.cli import build_parser

    def walk(parser, path):
        out = [path]
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    out += walk(sub, (*path, name))
        return out

    return walk(build_parser(), ())


@pytest.mark.parametrize("command", _help_commands(), ids=lambda c: " ".join(c) or "hipfrac")
def test_help_imports_nothing_heavy(command):
    argv = ["hipfrac", *command, "--help"]
    modules, out = _modules_after(f"sys.argv = {argv!r}\n"
                                  "import runpy\n"
                                  "runpy.run_module('hipfrac_core.cli', run_name='__main__', alter_sys=True)")
    assert "usage: hipfrac" in out
    core = [m for m in modules if m.startswith("hipfrac") and m not in HELP_MODULES_OK
            and not m.startswith("hipfrac_core.cli.")]
    assert (_heavy(modules), core) == ([], []), (
        f"`{' '.join(argv)}` imported {_heavy(modules)} through {core}: import the core inside the "
        "subcommand's run(), not when its parser is built")


def test_fall_help_shows_the_cores_defaults():
    """``hipfrac fall --help`` prints the defaults from a table, not the dynamics; the table is the core's."""
    from hipfrac_core.cli.fall import HELP_DEFAULTS, core_help_defaults

    assert HELP_DEFAULTS == core_help_defaults()
