"""The neck-shaft angle on short fields and bent shafts: error, stated uncertainty and flag (issue 24).

Cases -- each segmented at its full field and cropped from below by the
given millimetres (the field ending closer to the lesser trochanter):

* ``straight``: hip phantoms (straight shafts); error against the phantom's
  true angle;
* ``bent``: phantoms whose shaft is bent into a circular arc of radius R
  (200, 300 mm; to the image's right ``+`` or left ``-``) from 20 mm below
  the axes' intersection (the image warped as in
  ``tests/femur/test_angle_uncertainty.py``); error against the full field's
  angle, whose axis rests on the whole straight shaft;
* ``bone``: the CT femurs of ``../shared/data/bones`` projected as the
  phantoms are (clinical rotation, and 8 deg more or less), when present;
  error against the full field's angle.

Per case the table prints the angle error (deg), the stated standard
uncertainty ``u`` (deg), whether ``angle_uncertain`` is raised (``F``) and
``!`` where an error beyond 2 deg goes unflagged or exceeds ``2 u``.  The
summary counts, per kind, the flags, the misses (error > 2 deg, no flag),
the errors ``2 u`` does not cover (beyond the 0.5 deg the neck axis alone
errs by) and the full-length fields flagged.  Nothing is written to disk.
Run::

    PYTHONPATH=. python benchmarks/bench_short_necks.py [--phantoms N] [--no-bones] [--no-bent]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "femur"))

from test_angle_uncertainty import _bend  # noqa: E402

from hipfrac_core.femur.segmentation import segment_femur  # noqa: E402
from hipfrac_core.imaging.image import DXAImage  # noqa: E402
from hipfrac_core.phantoms.hip import make_hip_phantom, sample_hip_params  # noqa: E402
from hipfrac_core.qa.flags import flag_segmentation  # noqa: E402

BONES = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bones"
CROPS_MM = (0, 6, 12, 18, 24, 30)


def _seg(px, h, crop_mm):
    keep = px.shape[0] - int(crop_mm / h)
    return segment_femur(DXAImage.from_array(px[:keep], spacing_mm=h, intensity="areal_bmd_g_cm2", scan_type="hip"))


def _flagged(g) -> bool:
    return any(f.code == "angle_uncertain" and f.raised for f in flag_segmentation(g).flags)


def _cases(n_phantoms: int, bent: bool, bones: bool):
    """(kind, name, pixels, spacing mm, true angle deg or None: the full field's)."""
    for k in range(n_phantoms):
        seed = 11 + k
        ph = make_hip_phantom(sample_hip_params(np.random.default_rng(seed)), seed=seed,
                              side="left" if seed % 2 else "right")
        yield "straight", f"phantom {seed}", ph.image.pixels, ph.image.spacing_mm, ph.truth["neck_shaft_angle_deg"]
    if bent:
        for seed, side in ((3001, "left"), (3002, "right")):
            p = sample_hip_params(np.random.default_rng(seed), neck_width_mm=26.0, lt_distance_mm=30.0, lt_size_mm=7.5)
            ph = make_hip_phantom(p, seed=seed, side=side)
            px, h = ph.image.pixels, ph.image.spacing_mm
            y0 = float(np.asarray(segment_femur(ph.image).neck_axis_px)[1][1]) + 20.0 / h
            for radius in (200.0, 300.0):
                for sign in (1, -1):
                    yield ("bent", f"{seed} {side} R{radius:.0f}{'+' if sign > 0 else '-'}",
                           _bend(px, h, y0, radius, sign), h, None)
    if bones and BONES.is_dir():
        from hipfrac_core.phantoms.stl_projection import project_hip

        for femur, pelvis in (("LHDL_CT_femur_r", "LHDL_CT_pelvis_no_sacrum"), ("VAKHUM_CT_femur_r", None)):
            pel = BONES / f"{pelvis}.stl" if pelvis else None
            for seed, extra in ((0, 0.0), (1, 8.0), (2, -8.0)):
                pr = project_hip(BONES / f"{femur}.stl", pel, seed=seed)
                if extra:
                    pr = project_hip(BONES / f"{femur}.stl", pel, seed=seed,
                                     internal_rotation_deg=pr.rotation_deg + extra)
                yield "bone", f"{femur.split('_')[0]} rot{extra:+.0f}", pr.pixels, pr.spacing_mm, None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--phantoms", type=int, default=6, help="straight phantoms (default 6)")
    ap.add_argument("--no-bent", action="store_true", help="skip the bent phantoms")
    ap.add_argument("--no-bones", action="store_true", help="skip the CT femurs")
    args = ap.parse_args(argv)
    print(f"{'case':22s}" + "".join(f"{f'crop {c} mm':>18s}" for c in CROPS_MM))
    print(f"{'':22s}" + "".join(f"{'err / u':>18s}" for _ in CROPS_MM))
    stats: dict[str, dict[str, int]] = {}
    for kind, name, px, h, truth in _cases(args.phantoms, not args.no_bent, not args.no_bones):
        st = stats.setdefault(kind, {"n": 0, "flagged": 0, "miss": 0, "uncovered": 0, "full": 0, "full_flagged": 0,
                                     "err>2": 0})
        ref = truth
        cells = []
        for crop in CROPS_MM:
            g = _seg(px, h, crop)
            if not g:
                cells.append(f"{'refused':>18s}")
                continue
            if ref is None:  # the full field (crop 0, first) is the reference
                ref = g.neck_shaft_angle_deg
            err, u, fl = g.neck_shaft_angle_deg - ref, g.neck_shaft_angle_uncertainty_deg, _flagged(g)
            miss, uncovered = abs(err) > 2.0 and not fl, abs(err) > max(2.0 * u, 0.5)
            st["n"] += 1
            st["flagged"] += fl
            st["miss"] += miss
            st["uncovered"] += uncovered
            st["err>2"] += abs(err) > 2.0
            if crop == 0:
                st["full"] += 1
                st["full_flagged"] += fl
            cells.append(f"{err:+6.2f} /{u:5.2f} {'F' if fl else '.'}{'!' if miss or uncovered else ' '}")
        print(f"{name:22s}" + "".join(f"{c:>18s}" for c in cells), flush=True)
    print("\nkind       fields  flagged  err>2deg  missed  2u uncovered  full-length flagged")
    for kind, st in stats.items():
        print(f"{kind:10s} {st['n']:6d}  {st['flagged']:7d}  {st['err>2']:8d}  {st['miss']:6d}  {st['uncovered']:12d}"
              f"  {st['full_flagged']:d}/{st['full']:d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
