"""``hipfrac body WB_IMAGE --weight KG --height M --sex S``: segment parameters from a whole-body DXA.

Prints the rows of thesis Table 6.1 (segment lengths, masses, centres of
mass l' from the distal end, inertias about each link's CoM) and the
landmarks found; ``--json`` prints one JSON object; ``--out`` writes the
body as a segments JSON that ``hipfrac fall`` can read.
"""
from __future__ import annotations

import json

from hipfrac_core.cli.common import emit_json, fail, load_cli_image, positive_number
from hipfrac_core.errors import InputError

__all__ = ["register", "run"]


def register(sub) -> None:
    p = sub.add_parser("body", help="body segment parameters from a whole-body DXA image (Section 4.1)",
                       description="Segment masses, centres of mass and inertias (Eqs. 4.1-4.3) of the 3-link "
                                   "fall model, hip width and trochanteric soft-tissue thickness from a "
                                   "whole-body DXA image (DICOM, PNG, TIFF, JPEG or .npy).")
    p.add_argument("image", help="whole-body DXA image file")
    p.add_argument("--weight", required=True, type=float, metavar="KG", help="body mass, kg (Eq. 4.1's W)")
    p.add_argument("--height", required=True, type=float, metavar="M", help="body height, m")
    p.add_argument("--sex", required=True, choices=("female", "male"))
    p.add_argument("--spacing-mm", type=positive_number("mm"), default=None, metavar="MM",
                   help="pixel spacing, mm (overrides the file's; needed when the file has none)")
    p.add_argument("--landmarks", metavar="FILE.json",
                   help='JSON object of landmark overrides, e.g. {"left_knee": [120, 480]} (pixels x, y)')
    p.add_argument("--out", metavar="FILE.json", help="write the body (BodySegments JSON) for `hipfrac fall`")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run)


def read_landmarks(path) -> dict[str, tuple[float, float]]:
    """``--landmarks FILE.json``: landmark name -> (x, y) pixels, checked here (one line naming the problem)."""
    import math

    from hipfrac_core.body.from_dxa import LANDMARK_NAMES

    with open(path, encoding="utf-8") as fh:
        try:
            over = json.load(fh)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise InputError(f"--landmarks {path}: not valid JSON text ({e})") from None
    if not isinstance(over, dict):
        raise InputError(f"--landmarks {path} must hold a JSON object of name: [x, y] pixels, "
                         f"got a JSON {type(over).__name__}")
    out = {}
    for name, v in over.items():
        if name not in LANDMARK_NAMES:
            raise InputError(f"--landmarks {path}: unknown landmark {name!r}; expected one of "
                             f"{', '.join(LANDMARK_NAMES)}")
        ok = (isinstance(v, list) and len(v) == 2
              and all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in v))
        if not ok:
            raise InputError(f"--landmarks {path}: {name} must be [x, y] in pixels (two numbers), got {v!r}")
        out[name] = (float(v[0]), float(v[1]))
    return out


def run(args) -> int:
    from hipfrac_core.body.segments import from_de_leva
    from hipfrac_core.io_utils import atomic_write_text
    from hipfrac_core.pipeline import body_estimate

    # the core's range checks of sex, height and mass (BodyParameterError) before the image is read
    from_de_leva(sex=args.sex, height_m=args.height, mass_kg=args.weight)
    over = read_landmarks(args.landmarks) if args.landmarks else None
    img = load_cli_image(args.image, scan_type="whole_body", spacing_mm=args.spacing_mm, role="whole-body image")
    est = body_estimate(img, sex=args.sex, height_m=args.height, mass_kg=args.weight, landmarks=over)
    if not est or est.body is None:  # a successful estimate has its body
        return fail(f"could not estimate the body from {args.image}: {est.reason}", as_json=args.json, code=1)
    if args.out:
        atomic_write_text(args.out, json.dumps(est.body.to_dict(), indent=2) + "\n")
    if args.json:
        d = est.to_dict()
        d["image"] = {"path": str(args.image), "shape": list(img.shape), "spacing_mm": img.spacing_mm,
                      "provenance": img.provenance.to_dict()}
        if args.out:
            d["out"] = str(args.out)
        emit_json(d)
        return 0
    t = est.segment_table
    print(f"Segment parameters from {args.image} (spacing {img.spacing_mm:g} mm, {img.provenance.spacing_source})")
    print(f"{'':28s}{'shank':>10s}{'thigh':>10s}{'trunk':>10s}")
    rows = (("Segment length (m)", "length_m", "{:10.4f}"), ("Segment mass (kg)", "mass_kg", "{:10.3f}"),
            ("Mass centre l' (m)", "com_m", "{:10.4f}"), ("Inertia about CoM (kg m^2)", "inertia_kg_m2", "{:10.4f}"),
            ("Inertia about distal (kg m^2)", "inertia_distal_kg_m2", "{:10.4f}"))
    for label, key, fmt in rows:
        print(f"{label:28s}" + "".join(fmt.format(t[s][key]) for s in ("shank", "thigh", "trunk")))
    print(f"Body height {t['body_height_m']:.3f} m, body mass {t['body_mass_kg']:.1f} kg, "
          f"hip width {t['hip_width_m'] * 1000:.1f} mm, STT {t['stt_m'] * 1000:.1f} mm")
    print("Landmarks (px x, y): " + ", ".join(f"{k} ({v[0]:.1f}, {v[1]:.1f})" for k, v in est.landmarks_px.items()))
    for w in est.warnings:
        print(f"warning: {w}")
    return 0
