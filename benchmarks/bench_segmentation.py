"""Segmentation accuracy and speed on held-out hip phantoms (issue 4 acceptance table).

Run:  .venv/bin/python benchmarks/bench_segmentation.py [N] [--no-refine]

Seeds 5000.. are never used by the tests (tests use 1000-1049).  Prints the
median / 95th percentile / max of each error, the acceptance targets, the
time per image, and how often each head-circle method was used.
:func:`segmentation_errors` is the measurement (docs/model.md section 5 runs
it on fewer phantoms); :func:`main` prints it.
"""
from __future__ import annotations

import sys
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from hipfrac_core.femur.evaluation import METRICS, compare_to_truth
from hipfrac_core.femur.segmentation import SegmentationOptions, segment_femur
from hipfrac_core.phantoms.hip import make_hip_phantom

TARGETS = {"iou": ">= 0.95 (median)", "head_center_mm": "<= 1.0 median, <= 2.5 p95",
           "head_radius_mm": "<= 1.0 (median)", "neck_shaft_angle_deg": "<= 2 (median)",
           "neck_width_mm": "<= 1.0 (median)"}
#: First seed of the held-out phantoms (the tests use 1000-1049).
FIRST_SEED = 5000


@dataclass(frozen=True)
class SegmentationErrors:
    """Errors of ``segment_femur`` on held-out hip phantoms (``compare_to_truth``'s dicts, mm and deg).

    ``rows``: one dict per segmented phantom; ``times_s``: time per image
    (s, phantom generation excluded); ``methods``: how often each head-circle
    method was used; ``failures``: (seed, failed step, reason) of the others;
    ``shape``: the last image's (rows, columns) in pixels.
    """

    n: int
    refine_head: bool
    rows: tuple[dict, ...]
    times_s: tuple[float, ...]
    methods: dict
    failures: tuple[tuple, ...]
    shape: tuple[int, int]

    def to_dict(self) -> dict:
        return {"n": self.n, "refine_head": self.refine_head, "rows": list(self.rows), "times_s": list(self.times_s),
                "methods": dict(self.methods), "failures": [list(f) for f in self.failures],
                "shape": list(self.shape)}

    def values(self, metric: str) -> np.ndarray:
        """One metric over the segmented phantoms."""
        return np.array([r.get(metric, np.nan) for r in self.rows], dtype=float)


def segmentation_errors(n: int = 100, *, refine_head: bool = True, progress: bool = False) -> SegmentationErrors:
    """Segment ``n`` held-out hip phantoms (seeds 5000.., sides alternating) and compare each to its truth."""
    opts = SegmentationOptions(refine_head=refine_head)
    rows, times, methods, failures = [], [], Counter(), []
    segment_femur(make_hip_phantom(seed=1).image, options=opts)  # warm-up (imports, caches), not timed
    shape = (0, 0)
    for seed in tqdm(range(FIRST_SEED, FIRST_SEED + n), file=sys.stderr, desc="phantoms", disable=not progress):
        ph = make_hip_phantom(seed=seed, side="left" if seed % 2 else "right")
        shape = ph.image.shape
        t0 = time.perf_counter()
        g = segment_femur(ph.image, options=opts)
        times.append(time.perf_counter() - t0)
        e = compare_to_truth(g, ph.truth)
        if not e["ok"]:
            failures.append((seed, g.failed_step, g.reason))
            continue
        rows.append(e)
        m = [w for w in g.warnings if w.startswith("head circle:")]
        methods[m[0].split(":", 1)[1].split("(fallback")[0].strip() if m else "?"] += 1
    return SegmentationErrors(n, refine_head, tuple(rows), tuple(times), dict(methods), tuple(failures),
                              (int(shape[0]), int(shape[1])))


def main(argv: list[str]) -> None:
    n = int(argv[0]) if argv and argv[0].isdigit() else 100
    res = segmentation_errors(n, refine_head="--no-refine" not in argv, progress=True)
    print(f"hip phantoms: {n} (seeds {FIRST_SEED}-{FIRST_SEED + n - 1}, both sides, pelvis overlap, blur, noise), "
          f"spacing 0.5 mm, refine_head={res.refine_head}")
    print(f"segmented: {len(res.rows)}/{n}")
    print(f"{'metric':24s} {'median':>9s} {'p95':>9s} {'worst':>9s}   target")
    for k in METRICS:
        v = res.values(k)
        worst_p, worst = (5, v.min()) if k == "iou" else (95, v.max())
        print(f"{k:24s} {np.median(v):9.3f} {np.percentile(v, worst_p):9.3f} {worst:9.3f}"
              f"   {TARGETS[k]}{'   (iou: p5 and min)' if k == 'iou' else ''}")
    for k in ("head_radius_signed_mm", "neck_width_signed_mm"):
        print(f"{k:24s} {np.median(res.values(k)):+9.3f}  (bias)")
    v = res.values("neck_abmd_rel")
    print(f"{'neck_abmd_rel':24s} {np.nanmedian(v):9.3f} {np.nanpercentile(v, 95):9.3f}")
    t = np.array(res.times_s)
    print(f"time per image: median {np.median(t):.3f} s, mean {t.mean():.3f} s, max {t.max():.3f} s "
          f"(image {res.shape[0]} x {res.shape[1]} px)")
    print("head-circle method:", res.methods)
    for f in res.failures:
        print("FAILED", *f)


if __name__ == "__main__":
    main(sys.argv[1:])
