"""Mesh convergence of the FRIs (thesis Section 6.3.1, Fig. 6.4).

Runs the femur FE model on a hip phantom (segmented) from coarse to fine
meshes, P1 and P2, both load cases, prints FRI per ROI against the number
of nodes with the relative difference to the finest P2 solution (the
reference), and saves the plot to benchmarks/output/convergence_fe.png.
:func:`convergence` is the study (docs/model.md section 5 runs it with a
coarser reference and fewer meshes); :func:`main` prints it.

    .venv/bin/python benchmarks/convergence_fe.py [--seed 0] [--fixture]
"""
from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hipfrac_core.femur.analysis import run_femur_fe  # noqa: E402
from hipfrac_core.femur.geometry import ROI_NAMES  # noqa: E402
from hipfrac_core.femur.mesh import DEFAULT_MAX_AREA_MM2, mesh_femur  # noqa: E402

AREAS = (16.0, 8.0, 4.0, 2.0, 1.0, 0.5, 0.25)
REF_AREA = 0.125
FORCES = dict(impact_force_n=3000.0, joint_force_n=1500.0)
CASES = ("subject-specific", "fixed-head")


def hip_case(seed: int = 0, fixture: bool = False):
    """(image, geometry, label): a segmented hip phantom, else the test fixture."""
    if not fixture:
        try:
            from hipfrac_core.femur.segmentation import segment_femur
            from hipfrac_core.phantoms.hip import make_hip_phantom

            ph = make_hip_phantom(seed=seed, side="left")
            g = segment_femur(ph.image)
            if g:
                return ph.image, g, f"hip phantom seed {seed}"
            print(f"segmentation failed ({g.failed_step}: {g.reason}); using the test fixture", file=sys.stderr)
        except ImportError as e:
            print(f"hip phantom/segmentation unavailable ({e}); using the test fixture", file=sys.stderr)
    sys.path.insert(0, str(ROOT / "tests" / "femur"))
    from fe_fixtures import femur_like

    img, g = femur_like()
    return img, g, "femur-like test fixture"


def run(img, g, case, element, area):
    kw = dict(FORCES)
    if case == "fixed-head":
        kw.pop("joint_force_n")
    m = mesh_femur(g, max_area_mm2=area)
    return run_femur_fe(img, g, case=case, element=element, mesh=m, progress=False, **kw)


@dataclass(frozen=True)
class Convergence:
    """FRIs per ROI of one femur from coarse to fine meshes, against a P2 reference (both load cases).

    ``reference[case]``: the P2 solution at ``ref_area_mm2`` (mm^2);
    ``rows[(case, element, area_mm2)]``: (nodes, FRI per ROI, relative
    difference to the reference per ROI).
    """

    label: str
    ref_area_mm2: float
    reference: dict
    rows: dict

    def to_dict(self) -> dict:
        return {"label": self.label, "ref_area_mm2": self.ref_area_mm2,
                "reference": {c: {"n_nodes": r.n_nodes, "fri": dict(r.fri)} for c, r in self.reference.items()},
                "rows": [{"case": c, "element": e, "area_mm2": a, "n_nodes": n, "fri": dict(f), "rel": dict(rel)}
                         for (c, e, a), (n, f, rel) in self.rows.items()]}

    def worst(self, element: str, area_mm2: float, cases=CASES) -> float:
        """Largest |relative FRI difference| to the reference over the ROIs (and ``cases``) of one mesh."""
        return max(abs(v) for c in cases for v in self.rows[(c, element, area_mm2)][2].values())


def convergence(img, g, *, areas=AREAS, ref_area_mm2: float = REF_AREA, elements=("p1", "p2"),
                label: str = "", on_row=None) -> Convergence:
    """Run both load cases at every ``areas`` (mm^2) x ``elements`` mesh and at the P2 reference.

    ``on_row(case, element, area, result, rel)`` is called after each run
    (``on_row(case, None, None, reference, None)`` after each reference).
    """
    refs, rows = {}, {}
    for case in CASES:
        ref = refs[case] = run(img, g, case, "p2", ref_area_mm2)
        if on_row:
            on_row(case, None, None, ref, None)
        for element in elements:
            for a in areas:
                r = run(img, g, case, element, a)
                rel = {k: (r.fri[k] - ref.fri[k]) / ref.fri[k] for k in ROI_NAMES}
                rows[(case, element, a)] = (r.n_nodes, r.fri, rel)
                if on_row:
                    on_row(case, element, a, r, rel)
    return Convergence(label, ref_area_mm2, refs, rows)


def _print_row(case, element, a, r, rel):
    if element is None:
        print(f"\n## {case}  (reference P2 {r.n_nodes} nodes: " +
              ", ".join(f"{k} {r.fri[k]:.4f}" for k in ROI_NAMES) + ")")
        print(f"{'elem':4s} {'area_mm2':>8s} {'nodes':>7s} " + " ".join(f"{k[:12]:>12s}" for k in ROI_NAMES)
              + "   max |rel diff|")
        return
    worst = max(abs(v) for v in rel.values())
    print(f"{element:4s} {a:8.3g} {r.n_nodes:7d} " +
          " ".join(f"{r.fri[k]:.4f}({rel[k]*100:+.1f}%)" for k in ROI_NAMES) + f"   {worst*100:.2f}%")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fixture", action="store_true", help="use the test fixture instead of the phantom")
    args = ap.parse_args(argv)
    img, g, label = hip_case(args.seed, args.fixture)
    print(f"# FRI convergence on {label}; impact {FORCES['impact_force_n']:.0f} N, joint "
          f"{FORCES['joint_force_n']:.0f} N (subject-specific); reference: P2 at {REF_AREA} mm^2")
    conv = convergence(img, g, label=label, on_row=_print_row)
    rows = conv.rows
    worst = conv.worst("p1", DEFAULT_MAX_AREA_MM2)
    print(f"\nDefault P1 at {DEFAULT_MAX_AREA_MM2} mm^2: largest FRI difference to the reference {worst*100:.2f}%")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=False)
        for ax, case in zip(axes, CASES):
            for k, col in zip(ROI_NAMES, ("C0", "C2", "C4", "k")):
                for element, ls in (("p1", "-o"), ("p2", "--s")):
                    n = [rows[(case, element, a)][0] for a in AREAS]
                    f = [rows[(case, element, a)][1][k] for a in AREAS]
                    ax.semilogx(n, f, ls, color=col, ms=3, label=f"{k} {element.upper()}")
            ax.set_title(case)
            ax.set_xlabel("number of nodes")
            ax.set_ylabel("FRI (-)")
        axes[0].legend(fontsize=6, ncol=2)
        out = ROOT / "benchmarks" / "output"
        os.makedirs(out, exist_ok=True)
        fig.tight_layout()
        fig.savefig(out / "convergence_fe.png", dpi=120)
        print(f"plot: {out / 'convergence_fe.png'}")
    except Exception as e:  # the table is the result; the plot is a convenience
        print(f"(plot not written: {e})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
