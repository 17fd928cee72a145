"""Link mass, CoM and inertia from pixel masses (Eqs. 4.2-4.3) and the body level's independence of the phantoms."""
import ast
from pathlib import Path

import numpy as np
import pytest

import hipfrac_core.body
from hipfrac_core.body.link_moments import link_parameters


def test_rod_and_plate_closed_forms():
    # a thin uniform rod of mass 2 kg, length 0.5 m along z, sampled finely: I = m L^2 / 12 about the CoM
    n = 5000
    z = (np.arange(n) + 0.5) / n * 0.5
    d = link_parameters(np.full(n, 2.0 / n), np.zeros(n), z, (0.0, 0.0), (0.0, 0.5))
    assert d["mass_kg"] == pytest.approx(2.0)
    assert d["com_m"] == pytest.approx(0.25)
    assert d["inertia_kg_m2"] == pytest.approx(2.0 * 0.25 / 12, rel=1e-6)
    assert d["inertia_distal_kg_m2"] == pytest.approx(2.0 * 0.25 / 3, rel=1e-6)
    assert d["inertia_along_axis_part_kg_m2"] == pytest.approx(d["inertia_kg_m2"])
    assert d["inertia_across_axis_part_kg_m2"] < 1e-12
    # a square plate (side a, mass m) about its centre, normal to its plane: m a^2 / 6 (perpendicular-axis theorem)
    g = (np.arange(200) + 0.5) / 200 * 0.3
    X, Z = np.meshgrid(g, g)
    d = link_parameters(np.full(X.size, 1.0 / X.size), X.ravel(), Z.ravel(), (0.15, 0.0), (0.15, 0.3))
    assert d["inertia_kg_m2"] == pytest.approx(0.3**2 / 6, rel=1e-4)
    assert d["inertia_along_axis_part_kg_m2"] == pytest.approx(d["inertia_across_axis_part_kg_m2"], rel=1e-9)


def test_parallel_axis_theorem_and_frame_independence():
    rng = np.random.default_rng(4)
    m = rng.uniform(0.0, 1.0, 300)
    x, z = rng.normal(0.02, 0.05, 300), rng.uniform(0.0, 0.45, 300)
    d = link_parameters(m, x, z, (0.0, 0.0), (0.03, 0.44))
    r2 = d["com_m"] ** 2 + d["com_offset_m"] ** 2
    assert d["inertia_distal_kg_m2"] == pytest.approx(d["inertia_kg_m2"] + d["mass_kg"] * r2, rel=1e-12)
    # rotating and shifting the image frame changes nothing but the CoM's coordinates
    c, s = np.cos(0.7), np.sin(0.7)

    def move(px, pz):
        return c * px - s * pz + 1.3, s * px + c * pz - 0.4

    e = link_parameters(m, *move(x, z), move(0.0, 0.0), move(0.03, 0.44))
    for key in ("mass_kg", "length_m", "com_m", "com_offset_m", "inertia_kg_m2", "inertia_distal_kg_m2",
                "inertia_along_axis_part_kg_m2", "inertia_across_axis_part_kg_m2"):
        assert e[key] == pytest.approx(d[key], rel=1e-12, abs=1e-15), key


def _imports(path: Path, package: str) -> list[str]:
    """Absolute names of every module (and imported name) ``path`` imports, at any depth (lazy imports too)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package.split(".")[: len(package.split(".")) - node.level + 1] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            out.append(mod)
            out += [f"{mod}.{a.name}" for a in node.names]
    return out


def test_no_body_module_imports_the_phantoms():
    # the estimator must not share code with the ground truth it is validated against
    root = Path(hipfrac_core.body.__file__).parent
    files = sorted(root.rglob("*.py"))
    assert any(f.name == "from_dxa.py" for f in files)
    bad = [f"{f.name}: {m}" for f in files
           for m in _imports(f, ".".join(("hipfrac_core", "body", *f.parent.relative_to(root).parts)))
           if m == "hipfrac_core.phantoms" or m.startswith("hipfrac_core.phantoms.")]
    assert not bad, bad
