"""``hipfrac assess``: one patient through both levels of the model, with a report.

Writes report.json, report.pdf and report.html into ``--out`` (atomic,
de-identified unless ``--include-identifiers``).  With ``--json`` exactly one
JSON object goes to stdout: the files written and the key numbers.

Fall ensemble (issue 15): ``--ensemble N [--fall-prior FILE.json] [--seed S]
[--sensitivity]`` also simulates N plausible falls of the patient
(:func:`hipfrac_core.ensemble.run_ensemble`) and adds an ``ensemble`` object
to the summary and to report.json, and a section to the PDF/HTML.  N, the
seed and the resolved prior are options of the case
(``AssessOptions.ensemble_n`` / ``ensemble_seed`` / ``fall_prior``) and
enter its hash.  A prior file that cannot be used is refused before anything
is computed (exit 2, one line).

The steps are :func:`hipfrac_core.use_case.run_case`'s (the one use case).
A folder holding another case's report is refused unless ``--replace``.

Patient history (issue 14): ``--db DB [--patient KEY]`` files a complete
assessment in the patient's record in the case store once per case hash
before the report is written, and the report then has a "Trend over visits"
section (neck aBMD g/cm^2, T-score, neck FRI, impact force N by visit date)
when the store holds more than one visit of the patient
(:class:`hipfrac_core.report.Trend`).
"""
from __future__ import annotations

import argparse

from hipfrac_core.cli.common import (
    add_key_file_option,
    emit_json,
    load_cli_image,
    parse_head_circle,
    positive_number,
    stt_option_m,
    with_cli_hint,
)
from hipfrac_core.errors import InputError

__all__ = ["register", "run", "add_option_arguments", "options_from_args", "assess_and_report",
           "add_ensemble_arguments", "ensemble_options_from_args", "ENSEMBLE_MAX"]

#: Largest ``--ensemble N`` (members are held in memory: about 1 kB each).
ENSEMBLE_MAX = 65536


def _ensemble_size(text: str) -> int:
    """argparse ``type`` of ``--ensemble``: an integer 2..ENSEMBLE_MAX."""
    try:
        v = int(text)
    except ValueError:
        v = None
    if v is None or not 2 <= v <= ENSEMBLE_MAX:
        raise argparse.ArgumentTypeError(f"expected a whole number of falls from 2 to {ENSEMBLE_MAX}, got {text!r}")
    return v


_ensemble_size.__name__ = "number of falls"


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = None
    if v is None or v < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}")
    return v


_seed.__name__ = "seed"


def add_ensemble_arguments(p) -> None:
    """``--ensemble N``, ``--fall-prior``, ``--seed``, ``--sensitivity`` (``hipfrac assess``)."""
    g = p.add_argument_group("fall ensemble", "how much does the way of falling matter? (docs/model.md, "
                                              "'Fall ensemble')")
    g.add_argument("--ensemble", type=_ensemble_size, default=None, metavar="N",
                   help=f"also simulate N plausible sideways falls (2-{ENSEMBLE_MAX}) and report the FRI "
                        "distribution per region and load case")
    g.add_argument("--fall-prior", default=None, metavar="FILE.json",
                   help="fall prior (JSON, schema in docs/model.md); default: the bundled fall_prior_v1.json")
    g.add_argument("--seed", type=_seed, default=None, metavar="S",
                   help="seed of the ensemble's random numbers (default 0); the same seed gives the same numbers")
    g.add_argument("--sensitivity", action="store_true",
                   help="with --ensemble: Sobol' indices of the femoral-neck FRI per prior component "
                        "(a Saltelli sample of a few thousand more falls) and the effect of measurement errors "
                        "(STT, aBMD, head circle, pixel spacing; 8 more assessments)")


def add_option_arguments(p) -> None:
    """Model options shared by ``assess``, ``demo`` and ``cohort``."""
    p.add_argument("--element", choices=("p1", "p2"), default="p1", help="FE triangles: 3-node (thesis) or 6-node")
    p.add_argument("--max-area", type=positive_number("mm^2"), default=None, metavar="MM2",
                   help="target FE element area, mm^2")
    p.add_argument("--no-nonsubject-specific", action="store_true",
                   help="skip the Kroonenberg/Yoshikawa fixed-head FE cases (Figs. 6.7-6.9)")
    p.add_argument("--load-model", choices=("uniform", "normal"), default="uniform",
                   help="FE loads: uniform tractions in the force direction (default) or a pressure normal to "
                        "the contact arc with the same resultant (Section 5.4; docs/model.md)")


def options_from_args(args, **extra):
    from hipfrac_core.options import AssessOptions, FEOptions

    fe = FEOptions(element=args.element, max_area_mm2=args.max_area, load_model=args.load_model)
    return AssessOptions(fe=fe, nonsubject_specific=not args.no_nonsubject_specific, **extra)


def ensemble_options_from_args(args) -> dict:
    """The AssessOptions fields of ``--ensemble/--fall-prior/--seed`` (empty without ``--ensemble``)."""
    n = getattr(args, "ensemble", None)
    if n is None:
        for opt, given in (("--fall-prior", getattr(args, "fall_prior", None) is not None),
                           ("--seed", getattr(args, "seed", None) is not None),
                           ("--sensitivity", bool(getattr(args, "sensitivity", False)))):
            if given:
                raise InputError(f"{opt} needs --ensemble N (the number of falls to simulate)")
        return {}
    from hipfrac_core.ensemble.case import load_fall_prior  # heavy: only when an ensemble is asked for

    prior = load_fall_prior(getattr(args, "fall_prior", None))
    return {"ensemble_n": int(n), "ensemble_seed": int(args.seed or 0), "fall_prior": prior.to_dict()}


def register(sub) -> None:
    p = sub.add_parser("assess", help="two-level hip fracture risk assessment of one patient, with a report",
                       description="Whole-body DXA -> fall dynamics -> impact and joint force; hip DXA -> "
                                   "segmentation -> FE -> Fracture Risk Index. Writes report.json/.pdf/.html.")
    p.add_argument("--hip", required=True, metavar="HIP", help="hip DXA image (DICOM, PNG, TIFF, JPEG, .npy)")
    p.add_argument("--whole-body", default=None, metavar="WB",
                   help="whole-body DXA image; without it a de Leva body and the Eq. 6.3/6.4 regression are used")
    p.add_argument("--sex", required=True, choices=("female", "male"))
    p.add_argument("--height", required=True, type=float, metavar="M", help="body height, m")
    p.add_argument("--weight", required=True, type=float, metavar="KG", help="body mass, kg")
    p.add_argument("--age", type=float, default=None, metavar="Y", help="age, years")
    p.add_argument("--stt", type=float, default=None, metavar="MM", help="measured trochanteric soft tissue, mm")
    p.add_argument("--neck-abmd", type=float, default=None, metavar="G_PER_CM2",
                   help="scanner-reported femoral-neck aBMD, g/cm^2 (calibrates an uncalibrated hip image)")
    p.add_argument("--head-circle", default=None, metavar="X,Y,R", help="manual femoral-head circle, pixels")
    p.add_argument("--hip-spacing-mm", type=positive_number("mm"), default=None, metavar="MM",
                   help="pixel spacing of the hip image, mm (overrides the file's; needed when it has none)")
    p.add_argument("--wb-spacing-mm", type=positive_number("mm"), default=None, metavar="MM",
                   help="pixel spacing of the whole-body image, mm (overrides the file's)")
    p.add_argument("--include-identifiers", action="store_true",
                   help="put DICOM patient name/ID/birth date in the report (off by default)")
    add_option_arguments(p)
    add_ensemble_arguments(p)
    h = p.add_argument_group("patient history (case store)")
    h.add_argument("--db", default=None, metavar="DB",
                   help="add this assessment to the patient's record in a case store (a SQLite file, or a "
                        "postgresql:// URL); see hipfrac history")
    h.add_argument("--patient", default=None, metavar="KEY",
                   help="pseudonymous patient key in the store (default: a keyed hash of the DICOM Patient ID; "
                        "the ID itself is never stored)")
    add_key_file_option(h)
    p.add_argument("--out", required=True, metavar="DIR", help="output folder for the report files")
    p.add_argument("--replace", action="store_true",
                   help="replace a report of another case in --out (without it such a folder is refused)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run)


def assess_and_report(patient, *, options, corrections, out, include_identifiers: bool, as_json: bool,
                      sensitivity: bool = False, db=None, patient_key: str | None = None,
                      replace: bool = False, key_file: str | None = None) -> int:
    """Run the one use case (:func:`hipfrac_core.use_case.run_case`) and print its summary; the exit code.

    Returns 0, or 1 when a step of the assessment failed (the report says
    which and why; no ensemble is run then).
    """
    import sys

    from hipfrac_core.case import CaseInputs
    from hipfrac_core.use_case import run_case

    case = CaseInputs(patient, options, tuple(corrections))
    # one case per process: the body level computes in a forked child meanwhile (hipfrac_core.two_levels)
    run = run_case(case, out=out, sensitivity=sensitivity, include_identifiers=include_identifiers,
                   replace=replace, db=db, patient_key=patient_key, key_file=key_file, fork_body=True)
    a, summary = run.assessment, run.to_dict()
    if as_json:
        emit_json(summary)
        return 0 if run else 1
    print(f"report written to {run.out}: " + ", ".join(p.name for p in run.files.values()), file=sys.stderr)
    print(f"case {run.case_hash}")
    if run.visit is not None:
        what = "added to" if run.visit["new"] else "already in"
        print(f"{what} the record of patient {run.visit['patient_key']} in the case store "
              f"({run.visit['visits']} visit(s) stored)")
    body = a.record.get("body") or {}
    if body.get("route_label"):
        print(f"body: {body['route_label']}")
    for case_name, fri in summary["fri"].items():
        print(f"FRI {case_name}: " + ", ".join(f"{k} {v:.3f}" for k, v in fri.items()))
    ens = run.ensemble
    if ens:
        for case_name, by_roi in ens["load_cases"].items():
            s = by_roi["neck"]
            q = s["fri_quantiles"]
            print(f"ensemble of {ens['n']} falls, {case_name}, neck: median FRI {q['50']:.3f} "
                  f"(5-95 %: {q['5']:.3f}-{q['95']:.3f}), FRI > 1 in {100 * s['p_fri_gt_1']:.1f} "
                  f"+- {100 * s['p_fri_gt_1_se']:.1f} % of the simulated falls (not a fracture probability)")
    for w in run.warnings:
        print(f"warning: {w}", file=sys.stderr)
    if not a:
        from hipfrac_core.errors import failure_line

        line = failure_line(a.geometry, step=a.failed_step, reason=a.reason)
        print(f"assessment incomplete: {with_cli_hint(line)}", file=sys.stderr)
    return 0 if run else 1


#: Imported by pydicom only to download its test files (pydicom.data), which ``hipfrac assess`` never does.
_PYDICOM_DOWNLOADERS = ("requests", "tqdm")


def _start_process() -> None:
    """Set up this process for one case in two processes (:mod:`hipfrac_core.two_levels`), before numpy loads.

    * One BLAS thread: the forked child computes beside this process on the
      cores there are, and OpenBLAS's idle threads spin on them after each
      call (about 0.3 s of CPU per run on 2 cores); a user's
      ``OPENBLAS_NUM_THREADS`` is kept.  The results are the same bit for
      bit (tests/test_two_levels.py compares the paths).
    * pydicom without requests and tqdm, which its test-file downloader
      imports (0.05 s of CPU before any image is read); pydicom falls back to
      urllib for those downloads, and both import normally afterwards.
    * numpy.testing and numpy.f2py loaded lazily (:func:`_lazy_numpy_submodules`).
    """
    import os
    import sys

    if "numpy" not in sys.modules:  # too late once numpy (and OpenBLAS) is loaded: a caller's process
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    if "pydicom" in sys.modules:
        return
    blocked = [m for m in _PYDICOM_DOWNLOADERS if m not in sys.modules]
    for m in blocked:
        sys.modules[m] = None  # type: ignore[assignment]  # import of it raises ImportError
    try:
        import pydicom  # noqa: F401
    except ImportError:
        pass  # the loader says what is missing when a DICOM is read
    finally:
        for m in blocked:
            if m in sys.modules and sys.modules[m] is None:
                del sys.modules[m]
    _lazy_numpy_submodules()


#: numpy's submodules that scipy's array-API layer touches (``hasattr`` on every name of numpy) but never uses.
_LAZY_NUMPY = ("numpy.testing", "numpy.f2py")


def _lazy_numpy_submodules() -> None:
    """Make numpy.testing and numpy.f2py load on their first use (:class:`importlib.util.LazyLoader`).

    scipy's ``array_api_compat`` clones numpy's namespace with ``hasattr``
    on each of its names, which imports numpy.testing (with unittest) and
    numpy.f2py: 0.04-0.07 s of CPU on every path that imports
    scipy.sparse or scipy.ndimage, for modules nothing here uses (numpy.ma,
    numpy.random and numpy.polynomial are used: those stay eager).  A lazy
    module is the standard library's: the same module, executed when an
    attribute of it is first read.
    """
    import importlib.util
    import sys

    np = sys.modules.get("numpy")
    if np is None:
        return
    for name in _LAZY_NUMPY:
        if name in sys.modules:
            continue
        try:
            spec = importlib.util.find_spec(name)
        except (ImportError, ValueError):
            continue
        if spec is None or spec.loader is None:
            continue
        loader = importlib.util.LazyLoader(spec.loader)
        spec.loader = loader
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        setattr(np, name.rpartition(".")[2], module)  # as an import does (numpy's __getattr__ would import it)
        loader.exec_module(module)


def run(args) -> int:
    _start_process()
    from hipfrac_core.patient import Patient
    from hipfrac_core.report import prepare_output_folder

    corrections: tuple = ()
    if args.head_circle:
        from hipfrac_core.femur.geometry import Correction

        corrections = (Correction("head_circle", list(parse_head_circle(args.head_circle))),)
    patient = Patient(hip=args.hip, whole_body=args.whole_body, sex=args.sex, height_m=args.height,
                      mass_kg=args.weight, age_years=args.age, stt_m=stt_option_m(args.stt),
                      neck_abmd_g_cm2=args.neck_abmd)
    options = options_from_args(args, hip_spacing_mm=args.hip_spacing_mm, whole_body_spacing_mm=args.wb_spacing_mm,
                                include_identifiers=bool(args.include_identifiers),
                                **ensemble_options_from_args(args))  # a bad prior is refused here, before work
    out = prepare_output_folder(args.out)  # checked again with the case hash by run_case
    # Read both images before computing anything: a refusal then names the image and its option
    # (assess() reads them again; a DICOM header and pixels take milliseconds).
    load_cli_image(args.hip, scan_type="hip", spacing_mm=args.hip_spacing_mm, role="hip image (--hip)",
                   spacing_option="--hip-spacing-mm")
    if args.whole_body:
        load_cli_image(args.whole_body, scan_type="whole_body", spacing_mm=args.wb_spacing_mm,
                       role="whole-body image (--whole-body)", spacing_option="--wb-spacing-mm")
    if args.db is not None and args.patient is None:
        from hipfrac_core.store.visits import dicom_patient_id

        if dicom_patient_id(args.hip) is None:  # refused before the minutes of computing, not after
            raise InputError("--db needs --patient KEY: the hip image has no DICOM Patient ID to derive a "
                             "pseudonymous key from")
    return assess_and_report(patient, options=options, corrections=corrections, out=out,
                             include_identifiers=bool(args.include_identifiers), as_json=args.json,
                             sensitivity=bool(args.sensitivity), db=args.db, patient_key=args.patient,
                             replace=bool(args.replace), key_file=args.key_file)
