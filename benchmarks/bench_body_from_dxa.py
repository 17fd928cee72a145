"""Errors and time of body_from_whole_body over ~20 whole-body phantoms (issue 3).

Prints one row per phantom (sex, height, mass, BMI, body fat) with the errors
against the phantom's exact ground truth -- segment masses (%), centres of
mass l' (mm), inertias about the CoM (%), STT and hip width (mm) -- and the
time per image (phantom generation excluded), then the worst case per column.

    .venv/bin/python benchmarks/bench_body_from_dxa.py [--n 20] [--spacing-mm 2.4] [--seed 0]

:func:`phantom_errors` is the measurement (docs/model.md section 5 runs it on
fewer phantoms); :func:`main` prints it.
"""
from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import numpy as np

from hipfrac_core.body.from_dxa import body_from_whole_body
from hipfrac_core.phantoms.whole_body import make_whole_body_phantom

LINKS = ("shank", "thigh", "trunk")
#: Order of :attr:`PhantomErrors.errors`: mass (%), CoM l' (mm), inertia (%) per link, then STT, hip width (mm).
ERROR_NAMES = (*(f"mass_{k}_pct" for k in LINKS), *(f"com_{k}_mm" for k in LINKS),
               *(f"inertia_{k}_pct" for k in LINKS), "stt_mm", "hip_width_mm")
#: Acceptance limits of issue 3, same order as ERROR_NAMES (per link for the first nine).
LIMITS = (3.0,) * 3 + (10.0,) * 3 + (10.0,) * 3 + (3.0, 5.0)


@dataclass(frozen=True)
class PhantomErrors:
    """One phantom: its subject, the signed errors against its truth (``ERROR_NAMES``), the time per image (s).

    ``errors`` is None (and ``reason`` says why) when no body was found;
    ``landmarks_mm``: signed error along the body axis (+ = towards the feet, mm) per landmark name.
    """

    sex: str
    height_m: float
    mass_kg: float
    bmi_kg_m2: float
    body_fat: float
    time_s: float
    errors: tuple[float, ...] | None
    landmarks_mm: dict
    reason: str | None = None

    def to_dict(self) -> dict:
        return {"sex": self.sex, "height_m": self.height_m, "mass_kg": self.mass_kg, "bmi_kg_m2": self.bmi_kg_m2,
                "body_fat": self.body_fat, "time_s": self.time_s, "reason": self.reason,
                "errors": None if self.errors is None else dict(zip(ERROR_NAMES, self.errors)),
                "landmarks_mm": self.landmarks_mm}


def phantom_errors(n: int = 20, *, spacing_mm: float = 2.4, noise: float = 0.01, seed: int = 0,
                   mass_variation: float = 0.08) -> list[PhantomErrors]:
    """Run body_from_whole_body on ``n`` phantoms, alternately female and male, BMI evenly 16-40 kg/m^2.

    Heights are drawn uniformly (women 1.50-1.72 m, men 1.62-1.90 m) from
    ``seed``; phantom ``i`` has seed 1000 + i, pixel spacing ``spacing_mm``
    (mm), relative ``noise`` and segment mass fractions scattered with SD
    ``mass_variation`` around de Leva's.
    """
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        sex = ("female", "male")[i % 2]
        h = float(rng.uniform(1.50, 1.72) if sex == "female" else rng.uniform(1.62, 1.90))
        bmi = float(np.linspace(16, 40, n)[i])
        w = bmi * h * h
        ph = make_whole_body_phantom(sex=sex, height_m=h, mass_kg=w, seed=1000 + i, spacing_mm=spacing_mm,
                                     noise=noise, mass_variation=mass_variation)
        t0 = time.perf_counter()
        est = body_from_whole_body(ph.image, sex=sex, height_m=h, mass_kg=w)
        dt = time.perf_counter() - t0
        subject = dict(sex=sex, height_m=h, mass_kg=w, bmi_kg_m2=bmi, body_fat=float(ph.truth["body_fat"]), time_s=dt)
        if not est:
            out.append(PhantomErrors(**subject, errors=None, landmarks_mm={}, reason=est.reason))
            continue
        T, E = ph.truth["links"], est.segment_table
        r = ([100 * (E[k]["mass_kg"] / T[k]["mass_kg"] - 1) for k in LINKS]
             + [1000 * (E[k]["com_m"] - T[k]["com_m"]) for k in LINKS]
             + [100 * (E[k]["inertia_kg_m2"] / T[k]["inertia_kg_m2"] - 1) for k in LINKS]
             + [1000 * (est.body.stt_m - ph.truth["stt_m"]), 1000 * (est.body.hip_width_m - ph.truth["hip_width_m"])])
        lm: dict[str, list[float]] = {}
        for k in ("hip", "knee", "head_top", "sole"):
            keys = [f"left_{k}", f"right_{k}"] if k in ("hip", "knee") else [k]
            lm[k] = [float((est.landmarks_px[kk][1] - ph.truth["landmarks_px"][kk][1]) * spacing_mm) for kk in keys]
        out.append(PhantomErrors(**subject, errors=tuple(float(v) for v in r), landmarks_mm=lm))
    return out


def worst_errors(results: list[PhantomErrors]) -> dict[str, float]:
    """Largest |error| over the phantoms with a body, per ``ERROR_NAMES`` entry."""
    arr = np.abs(np.array([p.errors for p in results if p.errors is not None]))
    return dict(zip(ERROR_NAMES, (float(v) for v in arr.max(axis=0))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--spacing-mm", type=float, default=2.4)
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mass-variation", type=float, default=0.08,
                    help="SD of segment mass fractions around de Leva's (phantom)")
    a = ap.parse_args()
    head = (f"{'sex':6s}{'H m':>5s}{'W kg':>6s}{'BMI':>5s}{'fat':>5s} | " +
            " ".join(f"{'dm_' + k[:2] + '%':>7s}" for k in LINKS) + " | " +
            " ".join(f"{'dl_' + k[:2] + 'mm':>7s}" for k in LINKS) + " | " +
            " ".join(f"{'dI_' + k[:2] + '%':>7s}" for k in LINKS) + f" | {'dSTTmm':>6s} {'dHWmm':>6s} {'t s':>5s}")
    print(f"body_from_whole_body vs phantom truth, spacing {a.spacing_mm} mm, noise {a.noise}, "
          f"mass-fraction SD {a.mass_variation}")
    print(head)
    print("-" * len(head))
    results = phantom_errors(a.n, spacing_mm=a.spacing_mm, noise=a.noise, seed=a.seed,
                             mass_variation=a.mass_variation)
    lm_err: dict[str, list[float]] = {"hip": [], "knee": [], "head_top": [], "sole": []}
    for p in results:
        if p.errors is None:
            print(f"{p.sex:6s}{p.height_m:5.2f}{p.mass_kg:6.1f}{p.bmi_kg_m2:5.1f}  FAILED: {p.reason}")
            continue
        r = p.errors
        for k, v in p.landmarks_mm.items():
            lm_err[k] += v
        print(f"{p.sex:6s}{p.height_m:5.2f}{p.mass_kg:6.1f}{p.bmi_kg_m2:5.1f}{p.body_fat:5.2f} | " +
              " ".join(f"{v:+7.2f}" for v in r[0:3]) + " | " + " ".join(f"{v:+7.1f}" for v in r[3:6]) + " | " +
              " ".join(f"{v:+7.2f}" for v in r[6:9]) + f" | {r[9]:+6.2f} {r[10]:+6.2f} {p.time_s:5.2f}")
    print("-" * len(head))
    if any(p.errors is not None for p in results):
        worst = list(worst_errors(results).values())
        print(f"{'max |err|':27s} | " + " ".join(f"{v:7.2f}" for v in worst[0:3]) + " | " +
              " ".join(f"{v:7.1f}" for v in worst[3:6]) + " | " + " ".join(f"{v:7.2f}" for v in worst[6:9]) +
              f" | {worst[9]:6.2f} {worst[10]:6.2f}")
        print("acceptance (issue 3): mass 3 %, CoM 10 mm, inertia 10 %, STT 3 mm, hip width 5 mm")
    for k, v in lm_err.items():
        if v:
            print(f"landmark {k:8s} error along the body axis: mean {np.mean(v):+.2f} mm, SD {np.std(v):.2f} mm, "
                  f"max |.| {np.max(np.abs(v)):.2f} mm")
    times = [p.time_s for p in results]
    fails = sum(p.errors is None for p in results)
    print(f"time per image: median {np.median(times):.3f} s, max {np.max(times):.3f} s; failures {fails}/{a.n}")


if __name__ == "__main__":
    main()
