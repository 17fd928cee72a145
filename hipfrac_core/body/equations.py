"""Equations of motion of the 3-link, 3-DoF sideways-fall model (thesis Eq. 4.4, Appendix A).

The Lagrangian is built with sympy from the *positions* of the segment
centres of mass (their time derivatives are Eqs. A.1-A.6), exactly as the
thesis did with MAPLE, and Lagrange's equations (Eq. 4.4) are collected into

    H(q) q_dd + C(q, q_d) + G(q) = tau                      (Eq. A.13)

with q = (alpha, beta, gamma).  delta = asin(l1/l2 sin beta) (Eq. A.4) and
kappa is a constant.  Frame: x anterior, y lateral, z up, ankle at the
origin; the body falls towards -y.

Symbolic derivation is slow (seconds), so it is never done at run time: the
numeric functions live in two generated modules written by
:func:`write_generated` from one derivation (``python -m
hipfrac_core.body.equations`` regenerates both):
``hipfrac_core/body/_eom_generated.py`` (scalar, Python floats: one fall)
and ``hipfrac_core/body/_eom_vectorised_generated.py`` (the same
expressions on numpy arrays of members, for
:mod:`hipfrac_core.body.batch_fall`).  ``tests/body/test_fall_equations.py``
checks them against a fresh derivation and that regenerating them gives
exactly the committed text.

Corrections to the printed Appendix A (see the errata file):
* Eq. (A.9) prints the trunk's translational energy with the thigh's CoM
  velocity; we use the trunk's own CoM velocity (Eq. A.6).
* Rotational energies are 1/2 I |du/dt|^2 with u each link's unit vector and
  I its centroidal moment (slender-link assumption), which reproduces the
  printed A.7-A.9 rotational terms.

Units: SI (m, kg, kg m^2, rad, N m).

Examples
--------
>>> import numpy as np
>>> from hipfrac_core.body.equations import EomParams, mass_matrix
>>> p = EomParams(l1=0.43, l2=0.45, l3=0.85, lc1=0.24, lc2=0.26, lc3=0.35,
...               m1=8.0, m2=20.0, m3=48.0, I1=0.13, I2=0.31, I3=2.4, kappa=0.0)
>>> H = mass_matrix(p, np.array([0.1, 0.07, 0.2]))
>>> bool(np.allclose(H, H.T)) and bool(np.all(np.linalg.eigvalsh(H) > 0))
True
"""
from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hipfrac_core.units import G as _G

__all__ = [
    "EomParams",
    "params_from_body",
    "mass_matrix",
    "bias_vector",
    "gravity_vector",
    "energy",
    "accelerations",
    "inverse_dynamics",
    "derive_symbolic",
    "generated_source",
    "generated_sources",
    "write_generated",
    "GENERATED_FILES",
    "PARAM_NAMES",
]

#: Order of the numeric parameters passed to the generated functions.
PARAM_NAMES = ("l1", "l2", "l3", "lc1", "lc2", "lc3", "m1", "m2", "m3", "I1", "I2", "I3", "kappa", "g")


@dataclass(frozen=True)
class EomParams:
    """Numeric parameters of the equations of motion (SI units).

    ``l*`` link lengths (m), ``lc*`` centre of mass from the distal end
    (``l'`` of the thesis, m), ``m*`` masses (kg), ``I*`` centroidal
    moments of inertia (kg m^2), ``kappa`` the constant trunk angle (rad),
    ``g`` gravity (m/s^2).
    """

    l1: float
    l2: float
    l3: float
    lc1: float
    lc2: float
    lc3: float
    m1: float
    m2: float
    m3: float
    I1: float
    I2: float
    I3: float
    kappa: float
    g: float = _G

    def as_tuple(self) -> tuple[float, ...]:
        return tuple(float(getattr(self, n)) for n in PARAM_NAMES)


def params_from_body(body, *, kappa_rad: float, g: float = _G) -> EomParams:
    """:class:`EomParams` from a :class:`~hipfrac_core.body.segments.BodySegments`."""
    s, t, h = body.shank, body.thigh, body.trunk
    return EomParams(
        l1=s.length_m, l2=t.length_m, l3=h.length_m,
        lc1=s.com_m, lc2=t.com_m, lc3=h.com_m,
        m1=s.mass_kg, m2=t.mass_kg, m3=h.mass_kg,
        I1=s.inertia_kg_m2, I2=t.inertia_kg_m2, I3=h.inertia_kg_m2,
        kappa=float(kappa_rad), g=float(g),
    )


def _gen():
    # Imported lazily so that importing this module stays cheap when the
    # generated file is being (re)written.
    from hipfrac_core.body import _eom_generated

    return _eom_generated


def mass_matrix(p: EomParams, q) -> np.ndarray:
    """Inertia matrix H(q) of Eq. (A.13), shape (3, 3), kg m^2."""
    return _gen().mass_matrix(p.as_tuple(), np.asarray(q, dtype=float).tolist())


def bias_vector(p: EomParams, q, qd) -> np.ndarray:
    """Centrifugal/Coriolis vector C(q, q_dot) of Eq. (A.13), shape (3,), N m."""
    return _gen().bias_vector(p.as_tuple(), np.asarray(q, dtype=float).tolist(), np.asarray(qd, dtype=float).tolist())


def gravity_vector(p: EomParams, q) -> np.ndarray:
    """Gravity vector G(q) = dV/dq of Eq. (A.13), shape (3,), N m."""
    return _gen().gravity_vector(p.as_tuple(), np.asarray(q, dtype=float).tolist())


def energy(p: EomParams, q, qd) -> tuple[float, float]:
    """Kinetic and potential energy (T, V) in J (Eqs. A.11, A.12 corrected)."""
    T, V = _gen().energy(p.as_tuple(), np.asarray(q, dtype=float).tolist(), np.asarray(qd, dtype=float).tolist())
    return float(T), float(V)


def accelerations(p: EomParams, q, qd, tau=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Forward dynamics: q_dd = H^-1 (tau - C - G), rad/s^2."""
    H, rhs = _gen().dynamics(p.as_tuple(), np.asarray(q, dtype=float).tolist(), np.asarray(qd, dtype=float).tolist())
    return np.linalg.solve(H, np.asarray(tau, dtype=float) - rhs)


def inverse_dynamics(p: EomParams, q, qd, qdd) -> np.ndarray:
    """Joint moments tau = H q_dd + C + G (Eq. 4.4 read right to left), N m."""
    H, rhs = _gen().dynamics(p.as_tuple(), np.asarray(q, dtype=float).tolist(), np.asarray(qd, dtype=float).tolist())
    return H @ np.asarray(qdd, dtype=float) + rhs


# ---------------------------------------------------------------------------
# Symbolic derivation (sympy), used to generate _eom_generated.py and by tests
# ---------------------------------------------------------------------------
def derive_symbolic(*, simplify: bool = True):
    """Derive T, V, H, C, G symbolically.

    ``simplify=False`` skips the (slow) simplification of H; the result is
    mathematically identical (used by the tests to re-derive quickly).
    Each derivation is done once per process (sympy expressions are
    immutable; the dict returned is a fresh copy): the generator and the
    tests that re-derive share it.

    Returns
    -------
    dict
        ``params`` (tuple of sympy symbols in :data:`PARAM_NAMES` order),
        ``q``, ``qd``, ``qdd`` (plain symbols), ``T``, ``V`` (expressions),
        ``H`` (3x3 Matrix), ``C``, ``G`` (3x1 Matrices), ``positions``
        (dict name -> 3-vector in q).
    """
    d = dict(_derived(bool(simplify)))
    d["positions"] = dict(d["positions"])
    return d


@functools.cache
def _derived(simplify: bool) -> dict:
    """The derivation behind :func:`derive_symbolic`, cached (``simplify=True`` reuses the raw one)."""
    import sympy as sp

    if simplify:
        d = dict(_derived(False))
        H = d["H"]
        # H is symmetric (the Hessian of T in q_d, Eq. A.13), so only i <= j is simplified and mirrored:
        # the nine-entry simplify gives the same expressions, with a third fewer sympy calls.
        S = {(i, j): sp.simplify(H[i, j]) for i in range(3) for j in range(i, 3)}
        d["H"] = sp.Matrix(3, 3, lambda i, j: S[min(i, j), max(i, j)])
        return d

    t = sp.symbols("t")
    l1, l2, l3, lc1, lc2, lc3, m1, m2, m3, I1, I2, I3, kappa, g = params = sp.symbols(
        " ".join(PARAM_NAMES), positive=True
    )
    a_f, b_f, c_f = (sp.Function(n)(t) for n in ("alpha", "beta", "gamma"))
    delta = sp.asin(l1 / l2 * sp.sin(b_f))  # Eq. (A.4)

    # Unit vectors of the links (x anterior, y lateral, z up; fall towards -y).
    u1 = sp.Matrix([-sp.sin(b_f), -sp.cos(b_f) * sp.sin(a_f), sp.cos(b_f) * sp.cos(a_f)])
    u2 = sp.Matrix([sp.sin(delta), -sp.cos(delta) * sp.sin(a_f), sp.cos(delta) * sp.cos(a_f)])
    u3 = sp.Matrix([sp.sin(kappa), -sp.cos(kappa) * sp.sin(c_f), sp.cos(kappa) * sp.cos(c_f)])
    knee = l1 * u1
    hip = knee + l2 * u2
    r1 = lc1 * u1                 # shank CoM; its derivative is Eq. (A.1)
    r2 = knee + lc2 * u2          # thigh CoM, Eq. (A.3)
    r3 = hip + lc3 * u3           # trunk CoM, Eq. (A.6)

    def sq(v):
        return (v.T * v)[0, 0]

    # Translational + rotational kinetic energy (Eqs. A.7-A.9; A.9 corrected).
    T = sp.Rational(1, 2) * (
        m1 * sq(r1.diff(t)) + m2 * sq(r2.diff(t)) + m3 * sq(r3.diff(t))
        + I1 * sq(u1.diff(t)) + I2 * sq(u2.diff(t)) + I3 * sq(u3.diff(t))
    )
    V = g * (m1 * r1[2] + m2 * r2[2] + m3 * r3[2])  # Eq. (A.12)

    qf = [a_f, b_f, c_f]
    qs = sp.symbols("alpha beta gamma")
    qds = sp.symbols("alpha_d beta_d gamma_d")
    qdds = sp.symbols("alpha_dd beta_dd gamma_dd")
    # Derivatives and functions of t by plain symbols, all at once: xreplace swaps whole subtrees (a
    # derivative is matched before the function inside it), the same expressions as ``subs`` (derivatives
    # first, then functions) in a fraction of its time (no pattern matching).
    subs = {}
    for f, s2 in zip(qf, qdds):
        subs[f.diff(t, 2)] = s2
    for f, s1 in zip(qf, qds):
        subs[f.diff(t)] = s1
    for f, s0 in zip(qf, qs):
        subs[f] = s0

    # Lagrange's equations, Eq. (4.4): d/dt(dT/dq_d) - dT/dq + dV/dq = tau.
    eqs = []
    for f in qf:
        fd = f.diff(t)
        e = (T.diff(fd)).diff(t) - T.diff(f) + V.diff(f)
        eqs.append(e.xreplace(subs))
    eqs = sp.Matrix(eqs)
    H = eqs.jacobian(sp.Matrix(qdds))
    Vq = V.xreplace(subs)
    Gv = sp.Matrix([Vq.diff(s) for s in qs])
    # Eq. (4.4) is linear in q_dd, so C is what remains with q_dd = 0.
    Cv = eqs.xreplace({s2: sp.S.Zero for s2 in qdds}) - Gv
    return {
        "params": params,
        "q": qs,
        "qd": qds,
        "qdd": qdds,
        "T": T.xreplace(subs),
        "V": Vq,
        "H": H,
        "C": Cv,
        "G": Gv,
        "positions": {
            "knee": knee.xreplace(subs), "hip": hip.xreplace(subs), "shank_com": r1.xreplace(subs),
            "thigh_com": r2.xreplace(subs), "trunk_com": r3.xreplace(subs),
        },
    }


_HEADER = '''"""GENERATED by ``python -m hipfrac_core.body.equations`` -- do not edit.

Pure-numpy equations of motion of the 3-link sideways-fall model
(thesis Eq. A.13), derived symbolically in ``hipfrac_core.body.equations``.
``p`` is the parameter tuple in ``equations.PARAM_NAMES`` order (SI units),
``q`` = (alpha, beta, gamma) in rad, ``qd`` their rates in rad/s.
"""
from math import asin, cos, sin, sqrt

import numpy as np

__all__ = ["mass_matrix", "bias_vector", "gravity_vector", "energy", "dynamics"]
'''

# The vectorised twin: the same expressions with numpy's ufuncs bound to the names sympy
# prints (asin, cos, sin, sqrt), results written into arrays with the members first.
# {imports} becomes the ufuncs the expressions use (only those: the file passes ruff as it is).
_VECTOR_HEADER = '''"""GENERATED by ``python -m hipfrac_core.body.equations`` -- do not edit.

The equations of motion of ``_eom_generated.py`` (thesis Eq. A.13) on
arrays of members, for :mod:`hipfrac_core.body.batch_fall`: the same
expressions and common subexpressions, evaluated with numpy's ufuncs.
Every entry of ``p`` (``equations.PARAM_NAMES`` order, SI units), ``q`` =
(alpha, beta, gamma) (rad) and ``qd`` (rad/s) may be a scalar or an array;
all broadcast to one shape ``s`` (e.g. (n,) for n members).  Matrices come
back with shape ``s + (3, 3)``, vectors ``s + (3,)``, energies ``s``.
"""
import numpy as np
{imports}

__all__ = ["mass_matrix", "bias_vector", "gravity_vector", "energy", "dynamics"]


def _shape(*groups):
    """The broadcast shape of every entry of the argument tuples."""
    return np.broadcast_shapes(*(np.shape(v) for g in groups for v in g))
'''

#: File names of the generated modules, in the order :func:`generated_sources` returns them.
GENERATED_FILES = ("_eom_generated.py", "_eom_vectorised_generated.py")


def _function_parts(args_unpack, outputs):
    """Unpacking and common-subexpression lines of one function, and its output expressions.

    One ``sympy.cse`` per function, shared by the scalar and the vectorised
    module, so both evaluate exactly the same expressions.
    """
    import sympy as sp
    from sympy.printing.pycode import PythonCodePrinter

    replacements, reduced = sp.cse(outputs, symbols=sp.numbered_symbols("x"), optimizations="basic")
    lines = []
    for arg, names in args_unpack:
        if names:
            lines.append(f"    {', '.join(names)}, = {arg}")
    printer = PythonCodePrinter({"fully_qualified_modules": False})
    for sym, expr in replacements:
        lines.append(f"    {sym} = {printer.doprint(expr)}")
    return lines, [printer.doprint(e) for e in reduced]


def _scalar_mat(e):
    return f"np.array([[{e[0]}, {e[1]}, {e[2]}], [{e[3]}, {e[4]}, {e[5]}], [{e[6]}, {e[7]}, {e[8]}]])"


def _vector_fill(name, shape, exprs):
    """Lines allocating ``name`` with trailing ``shape`` and writing each entry (row-major)."""
    lines = [f"    {name} = np.empty(_s + {shape!r})"]
    if shape == (3, 3):
        lines += [f"    {name}[..., {k // 3}, {k % 3}] = {e}" for k, e in enumerate(exprs)]
    else:
        lines += [f"    {name}[..., {k}] = {e}" for k, e in enumerate(exprs)]
    return lines


def generated_sources() -> dict[str, str]:
    """Source texts of the scalar and the vectorised module, by file name (a few seconds: sympy).

    Both come from one derivation (:func:`derive_symbolic`) and one set of
    common subexpressions per function; ``tests/body/test_fall_equations.py``
    checks that they equal the committed files.
    """
    d = derive_symbolic()
    pnames = [str(s) for s in d["params"]]
    qn = [str(s) for s in d["q"]]
    qdn = [str(s) for s in d["qd"]]
    H, C, G = d["H"], d["C"], d["G"]
    Hflat = [H[i, j] for i in range(3) for j in range(3)]
    Cl = [C[i] for i in range(3)]
    Gl = [G[i] for i in range(3)]
    pq, pqd = [("p", pnames), ("q", qn)], [("p", pnames), ("q", qn), ("qd", qdn)]
    # name, arguments, outputs, the scalar return statement, the vectorised result lines
    functions = [
        ("mass_matrix", pq, Hflat, lambda e: "return " + _scalar_mat(e),
         lambda e: _vector_fill("_H", (3, 3), e) + ["    return _H"]),
        ("bias_vector", pqd, Cl, lambda e: f"return np.array([{e[0]}, {e[1]}, {e[2]}])",
         lambda e: _vector_fill("_v", (3,), e) + ["    return _v"]),
        ("gravity_vector", pq, Gl, lambda e: f"return np.array([{e[0]}, {e[1]}, {e[2]}])",
         lambda e: _vector_fill("_v", (3,), e) + ["    return _v"]),
        ("energy", pqd, [d["T"], d["V"]], lambda e: f"return ({e[0]}, {e[1]})",
         lambda e: [f"    _T = np.broadcast_to({e[0]}, _s).astype(float)",
                    f"    _V = np.broadcast_to({e[1]}, _s).astype(float)", "    return (_T, _V)"]),
        # H and C+G together with shared subexpressions: the fast path for solve_ivp and the batch
        ("dynamics", pqd, Hflat + [C[i] + G[i] for i in range(3)],
         lambda e: "return (" + _scalar_mat(e[:9]) + f", np.array([{e[9]}, {e[10]}, {e[11]}]))",
         lambda e: _vector_fill("_H", (3, 3), e[:9]) + _vector_fill("_v", (3,), e[9:]) + ["    return (_H, _v)"]),
    ]
    scalar, vector = [_HEADER], [_VECTOR_HEADER]
    for name, args, outputs, ret, fill in functions:
        body, exprs = _function_parts(args, outputs)
        sig = f"def {name}({', '.join(a for a, _ in args)}):"
        scalar.append("\n".join([sig, *body, "    " + ret(exprs)]) + "\n")
        shape = f"    _s = _shape({', '.join(a for a, _ in args)})"
        vector.append("\n".join([sig, *body, shape, *fill(exprs)]) + "\n")
    used = [f for f in ("asin", "cos", "sin", "sqrt") if re.search(rf"\b{f}\(", "".join(vector[1:]))]
    imports = (["from numpy import arcsin as asin"] if "asin" in used else []) + (
        ["from numpy import " + ", ".join(f for f in used if f != "asin")] if set(used) - {"asin"} else [])
    vector[0] = _VECTOR_HEADER.replace("{imports}", "\n".join(imports))
    out = {}
    for fname, parts in zip(GENERATED_FILES, (scalar, vector)):
        src = "\n\n".join(parts)
        # sympy prints math functions bare (sin, cos, asin, sqrt); make sure nothing else slipped in.
        assert "sympy" not in src
        out[fname] = src.replace("math.", "")
    return out


def generated_source() -> str:
    """Source text of ``_eom_generated.py`` (takes a few seconds: sympy)."""
    return generated_sources()[GENERATED_FILES[0]]


def write_generated(directory: str | Path | None = None) -> tuple[Path, ...]:
    """(Re)write both generated modules atomically (default: beside this file); returns their paths."""
    from hipfrac_core.io_utils import atomic_write_text

    folder = Path(directory) if directory else Path(__file__).parent
    paths = []
    for fname, src in generated_sources().items():
        p = folder / fname
        atomic_write_text(p, src)
        p.chmod(0o644)  # the atomic temp file is private; a source file is not
        paths.append(p)
    return tuple(paths)


if __name__ == "__main__":  # pragma: no cover
    for _p in write_generated():
        print(_p)
