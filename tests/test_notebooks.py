"""The teaching notebooks run top to bottom, show a figure, and define no physics.

Every notebook in ``notebooks/`` is executed with nbclient in a fresh
kernel (offline; outputs are not written back).  The tests check that

1. every code cell runs without error;
2. at least one cell displays a figure: a PNG (matplotlib), a HoloViews /
   Bokeh / Panel view (``application/vnd.holoviews_exec.v0+json`` or
   ``application/vnd.bokehjs_exec.v0+json`` together with a ``text/plain``
   repr -- the extension-loading cells emit the payload without one), or an
   HTML ``<iframe`` (the inline meshcat animation);
3. the notebook works offline: no output loads JavaScript from a CDN
   (Bokeh/Panel resources are inlined);
4. the notebook ends with an "Exercises" cell;
5. **the no-physics rule**: a notebook teaches the model by *calling*
   ``hipfrac_core``, never by re-implementing it.  Its code cells (parsed
   with :mod:`ast`) may not

   * define functions, classes or lambdas (anything worth a function
     belongs in the core, with a test);
   * call the elementary functions equations are built from -- ``sqrt``,
     ``exp``, ``log``, trigonometric and hyperbolic functions, ``power``,
     ``hypot``, ``norm``, ``gradient``, ``trapezoid``/``cumsum``-style
     integrators -- nor sympy's ``diff``/``integrate``/``solve``/``lambdify``
     (the Lagrangian is derived by the core's own function);
   * raise to a non-integer or non-literal power (``x ** 1.49``);
   * contain a model coefficient of the thesis as a literal (6850, 1.49,
     71000, 8.25, 2.72, 9.81, the Table 4.1/4.2 and Eq. 6.3/6.4
     coefficients ...);
   * import scipy (integrators, fits and statistics live in the core).

   Plain arithmetic for display (unit conversion by a named constant from
   ``hipfrac_core.units``, differences, ratios, ``**2`` for BMI) is allowed.

A notebook whose core modules (notebook metadata ``hipfrac.requires``) cannot
be imported fails, naming them.
"""
from __future__ import annotations

import ast
import importlib.util
import json
import os
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NB_DIR = ROOT / "notebooks"
NOTEBOOKS = sorted(NB_DIR.glob("[0-9][0-9]_*.ipynb"))

FIGURE_MIMES = (
    "image/png",
    "image/svg+xml",
    "application/vnd.holoviews_exec.v0+json",
    "application/vnd.bokehjs_exec.v0+json",
)

FORBIDDEN_CALLS = {
    "sqrt", "cbrt", "exp", "expm1", "log", "log10", "log2", "log1p",
    "sin", "cos", "tan", "arcsin", "arccos", "arctan", "arctan2",
    "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh",
    "power", "float_power", "hypot", "norm", "gradient",
    "trapz", "trapezoid", "cumtrapz", "cumulative_trapezoid", "cumsum", "simpson",
    "odeint", "solve_ivp", "quad", "curve_fit", "polyfit", "lstsq",
    # sympy: the derivation must come from hipfrac_core.body.equations
    "diff", "integrate", "dsolve", "solve", "lambdify", "Derivative", "Integral",
    "euler_equations", "LagrangesMethod",
}

#: Coefficients of the thesis's equations that must only live in the core.
MODEL_LITERALS = {
    6850.0, 1.49, 71000.0, 8.25, 2.72, 9.81, 9.80665,
    0.811, 0.261, 0.769, 0.504, 0.517, 0.349, 0.628, 0.192,
    12.51, 442.28, 60.78, 3.41, 3.99, 4.27, 1.19, 0.5047, 5138.5, 17.91, 5748.0,
    0.0818, 0.0084, 0.0059, 0.0007,
}

FORBIDDEN_IMPORTS = ("scipy",)

#: Hosts of the Bokeh/Panel JavaScript a notebook must not load (it has to work
#: offline).  (The inlined BokehJS still mentions cdn.jsdelivr.net: it fetches
#: MathJax from there lazily, only to typeset LaTeX labels, which the notebooks
#: do not use.)
CDN_HOSTS = ("cdn.bokeh.org", "cdn.holoviz.org")


def physics_violations(source: str) -> list[str]:
    """Reasons why a code cell breaks the no-physics rule (empty if none).

    >>> physics_violations("import numpy as np\\nbmi = 62 / 1.6**2")
    []
    >>> physics_violations("y = x ** 0.5")
    ["line 1: non-integer power '** 0.5'"]
    """
    lines = [ln for ln in source.splitlines() if not ln.lstrip().startswith(("%", "!"))]
    tree = ast.parse("\n".join(lines))
    out: list[str] = []
    for node in ast.walk(tree):
        ln = getattr(node, "lineno", "?")
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            out.append(f"line {ln}: defines function {node.name!r}")
        elif isinstance(node, ast.ClassDef):
            out.append(f"line {ln}: defines class {node.name!r}")
        elif isinstance(node, ast.Lambda):
            out.append(f"line {ln}: defines a lambda")
        elif isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else None
            if name in FORBIDDEN_CALLS:
                out.append(f"line {ln}: calls {name}() -- use the core's function")
        elif isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow):
            e = node.right
            if not (isinstance(e, ast.Constant) and isinstance(e.value, int)):
                out.append(f"line {ln}: non-integer power '** {ast.unparse(e)}'")
        elif isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) \
                and not isinstance(node.value, bool):
            if float(node.value) in MODEL_LITERALS:
                out.append(f"line {ln}: model coefficient {node.value!r} as a literal")
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            for m in mods:
                if m.split(".")[0] in FORBIDDEN_IMPORTS:
                    out.append(f"line {ln}: imports {m} -- the core owns numerics")
    return out


def _code_cells(nb: dict) -> list[str]:
    return ["".join(c["source"]) if isinstance(c["source"], list) else c["source"]
            for c in nb["cells"] if c["cell_type"] == "code"]


def _load(path: Path) -> dict:
    return json.loads(path.read_text())


def _missing_modules(nb: dict) -> list[str]:
    req = nb.get("metadata", {}).get("hipfrac", {}).get("requires", [])
    missing = []
    for mod in req:
        try:
            found = importlib.util.find_spec(mod) is not None
        except ModuleNotFoundError:
            found = False
        if not found:
            missing.append(mod)
    return missing


def _has_figure(nb) -> bool:
    """A PNG/SVG, an inline iframe, or a HoloViews/Bokeh/Panel *view*.

    ``hv.extension()``/``pn.extension()`` also emit an exec payload but no
    ``text/plain`` repr; a displayed view carries both, so only that counts.
    """
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            data = out.get("data", {})
            if "image/png" in data or "image/svg+xml" in data:
                return True
            if "<iframe" in str(data.get("text/html", "")):
                return True
            if any(m in data for m in FIGURE_MIMES[2:]) and "text/plain" in data:
                return True
    return False


def test_notebooks_exist():
    names = {p.stem for p in NOTEBOOKS}
    assert names == {
        "01_body_from_dxa", "02_fall_dynamics", "03_impact_model",
        "04_femur_segmentation", "05_fe_and_fri", "06_cohort_study", "07_fall_ensemble", "08_segmentation_qa",
    }


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_defines_no_physics(path):
    nb = _load(path)
    bad = []
    for i, src in enumerate(_code_cells(nb)):
        bad += [f"code cell {i}: {v}" for v in physics_violations(src)]
    assert not bad, f"{path.name} breaks the no-physics rule:\n" + "\n".join(bad)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_ends_with_exercises(path):
    nb = _load(path)
    last_md = [c for c in nb["cells"] if c["cell_type"] == "markdown"][-1]
    text = "".join(last_md["source"])
    assert "Exercises" in text
    n_items = sum(1 for ln in text.splitlines() if ln.lstrip()[:2] in ("1.", "2.", "3.", "4."))
    assert 2 <= n_items <= 4, f"{path.name}: expected 2-3 exercises, found {n_items}"


def test_notebooks_match_their_generator():
    """The committed .ipynb files are what notebooks/_build_notebooks.py writes (no hand edits)."""
    import importlib.util as iu

    spec = iu.spec_from_file_location("_build_notebooks", NB_DIR / "_build_notebooks.py")
    gen = iu.module_from_spec(spec)
    spec.loader.exec_module(gen)
    for name, fn in gen.NOTEBOOKS.items():
        want = [(c["cell_type"], c["source"]) for c in fn().cells]
        have = [(c["cell_type"], "".join(c["source"]) if isinstance(c["source"], list) else c["source"])
                for c in _load(NB_DIR / f"{name}.ipynb")["cells"]]
        assert have == want, f"{name}.ipynb differs from its generator; run notebooks/_build_notebooks.py"


def test_checker_catches_physics():
    """The rule can fail: each kind of violation is reported."""
    assert physics_violations("def f(x):\n    return x")
    assert physics_violations("class A: pass")
    assert physics_violations("g = lambda t: t")
    assert physics_violations("import numpy as np\nv = np.sqrt(2 * 9.0 * h)")
    assert physics_violations("F = m * 9.81")
    assert physics_violations("E = 6850 * rho ** 1.49")
    assert physics_violations("import sympy as sp\nsp.diff(T, q)")
    assert physics_violations("from scipy.integrate import solve_ivp")
    assert physics_violations("K = M * w ** n")
    assert not physics_violations("bmi = mass_kg / height_m ** 2\nrel = (a - b) / b")
    assert not physics_violations("%matplotlib inline\nx = 1")


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes_and_shows_a_figure(path, tmp_path):
    import nbclient
    import nbformat

    nb = nbformat.read(str(path), as_version=4)
    missing = _missing_modules(nb)
    assert not missing, f"{path.name} needs {', '.join(missing)}, which cannot be imported"
    env_backup = os.environ.pop("BOKEH_RESOURCES", None)  # keep Bokeh inline (offline)
    try:
        client = nbclient.NotebookClient(
            nb, timeout=300, kernel_name="python3",
            resources={"metadata": {"path": str(NB_DIR)}},
        )
        t0 = time.perf_counter()
        client.execute()
        elapsed = time.perf_counter() - t0
    finally:
        if env_backup is not None:
            os.environ["BOKEH_RESOURCES"] = env_backup
    print(f"{path.name}: executed in {elapsed:.1f} s")
    assert _has_figure(nb), f"{path.name} displays no figure"
    # offline: the Bokeh/Panel JS must be inlined, not fetched from a CDN
    text = nbformat.writes(nb)
    cdn = [u for u in CDN_HOSTS if u in text]
    assert not cdn, f"{path.name} loads JavaScript from {cdn}; use hv.extension(..., inline=True)"
