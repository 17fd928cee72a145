"""``hipfrac cohort MANIFEST.csv --out DIR [--db DB]``: assess every patient of a manifest on Dask, then the statistics.

Resumable by content: a patient is skipped only when DIR/patients holds its
result for the same inputs (case hash of the image files, the manifest row
and the options); a changed row or a replaced image re-runs that patient and
the progress output says why.  A failing patient is recorded and never stops
the run; progress on stderr.  Writes DIR/results.csv (or .parquet),
DIR/patients/<id>.json and DIR/statistics/ (Tables 6.4-6.8, the Eq. 6.3/6.4
refit, Fig. 6.10, ROC).  ``--ensemble N`` also simulates N plausible falls per
patient: per-ROI shares of falls past yield (FRI > 1) and median FRIs join
the table, and Table 6.8 adds the AUC and OR of the neck share.

``--db DB`` (a case store, as ``hipfrac qa``) applies each scan's newest
segmentation review: a corrected scan is assessed with the review's
corrections, an accepted, open or unreviewed one automatically, and a
rejected one is not assessed -- recorded with ``status = "rejected"`` and
who rejected it, when and why, counted in ``n_rejected`` (not a failure).
The decision is part of the case, so a re-run after new reviews re-runs
exactly the patients whose decision changed.  Each new successful
assessment joins the patient's history in the store (once per case hash;
the patient is the store's keyed hash of ``patient_id``, which is not
stored).

Exit codes: 0 when every patient has a result (a rejected scan counts as one); 3 when the run finished but
some patients failed (each recorded with its error; ``"ok": false`` and
``n_failed`` in the JSON); 2 when the input was refused (nothing written;
also a store hipfrac cannot open, e.g. one written by a newer hipfrac);
1 for a bug.
"""
from __future__ import annotations

from hipfrac_core.cli.common import add_key_file_option, emit_json, fail

__all__ = ["register", "run", "EXIT_FAILED_PATIENTS"]

#: Exit code of a cohort run that finished with failed patients (0: all succeeded; 2: refused; 1: a bug).
EXIT_FAILED_PATIENTS = 3


def _add_ensemble_arguments(p) -> None:
    """``--ensemble N``, ``--seed``, ``--fall-prior`` (the option types and checks of ``hipfrac assess``)."""
    from hipfrac_core.cli import assess as A

    g = p.add_argument_group("fall ensemble", "per patient, N plausible sideways falls (docs/model.md, "
                                              "'Fall ensemble'); adds per-ROI shares of falls past yield and "
                                              "medians to the table and the neck share to Table 6.8")
    g.add_argument("--ensemble", type=A._ensemble_size, default=None, metavar="N",
                   help=f"simulate N falls per patient (2-{A.ENSEMBLE_MAX})")
    g.add_argument("--fall-prior", default=None, metavar="FILE.json",
                   help="fall prior (JSON, schema in docs/model.md); default: the bundled fall_prior_v1.json")
    g.add_argument("--seed", type=A._seed, default=None, metavar="S",
                   help="seed of the ensemble's random numbers (default 0); the same seed gives the same numbers")


def register(sub) -> None:
    p = sub.add_parser("cohort", help="run a manifest of patients on Dask (resumable) and the cohort statistics",
                       description=__doc__.split("\n\n")[1] if __doc__ else None)
    p.add_argument("manifest", metavar="MANIFEST.csv", help="one row per patient (see hipfrac_core.cohort.manifest)")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--db", default=None, metavar="PATH|URL",
                   help="case store (a SQLite file or a postgresql:// URL, as hipfrac qa) whose segmentation "
                        "reviews decide each scan: corrected -> its corrections, rejected -> not assessed; new "
                        "assessments join the patients' history")
    add_key_file_option(p)
    eng = p.add_mutually_exclusive_group()
    eng.add_argument("--workers", type=int, default=2, metavar="N",
                     help="LocalCluster worker processes (0 = in-process, no Dask); default 2")
    eng.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="an existing Dask scheduler")
    p.add_argument("--threads", action="store_true", help="LocalCluster workers as threads instead of processes")
    p.add_argument("--format", choices=("csv", "parquet"), default="csv", help="results table format")
    p.add_argument("--retry-failed", action="store_true", help="re-run patients whose earlier run failed")
    p.add_argument("--no-stats", action="store_true", help="skip the statistics tables and plots")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--include-paths", action="store_true",
                   help="store absolute image paths in patients/<id>.json and the results table (default: no "
                        "path at all, '<hip image>'; a file or folder name can hold a patient's name)")
    from hipfrac_core.cli.assess import add_option_arguments

    add_option_arguments(p)
    _add_ensemble_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run)


def run(args) -> int:
    import sys
    from pathlib import Path

    from hipfrac_core.cli.assess import ensemble_options_from_args, options_from_args
    from hipfrac_core.cohort.manifest import read_manifest
    from hipfrac_core.cohort.runner import run_cohort
    from hipfrac_core.errors import HipfracError

    store = None
    try:
        from hipfrac_core.report.publish import refuse_link

        refuse_link(args.out)  # before the store is opened (or created) and anything is computed
        rows = read_manifest(args.manifest)
        options = options_from_args(args, **ensemble_options_from_args(args))
        if args.db is not None:
            from hipfrac_core.cohort.reviews import open_store

            store = open_store(args.db, key_file=args.key_file)
            store.require_key()  # every row is looked up by its Patient ID's key: refused before any work
        res = run_cohort(rows, args.out, options=options, workers=args.workers, scheduler=args.scheduler,
                         processes=not args.threads, fmt=args.format, retry_failed=args.retry_failed,
                         progress=not args.no_progress, manifest_dir=Path(args.manifest).resolve().parent,
                         include_paths=args.include_paths, store=store)
    except (HipfracError, OSError) as e:
        from hipfrac_core.cli.common import os_error_message

        return fail(str(e) if isinstance(e, HipfracError) else os_error_message(e), as_json=args.json)
    finally:
        if store is not None:
            store.close()
    out = res.to_dict()
    if not args.no_stats:
        from hipfrac_core.cohort.summary import write_statistics
        from hipfrac_core.io_utils import safe_join

        stats = write_statistics(res.table, safe_join(args.out, "statistics"))
        out["statistics"] = {k: str(v) for k, v in stats.items()}
        out["statistics_not_computed"] = dict(stats.not_computed)
        if stats.no_statistics:
            out["no_statistics"] = f"no statistics could be computed: {stats.no_statistics}"
        for line in stats.messages():
            print(f"hipfrac: {line}", file=sys.stderr)
    ok = res.n_failed == 0
    if args.json:
        emit_json({"ok": ok, **out})
    else:
        changed = f", {len(res.reruns)} re-run for changed inputs" if res.reruns else ""
        rejected = f", {res.n_rejected} rejected (segmentation rejected in review)" \
            if args.db is not None or res.n_rejected else ""
        print(f"{res.n_ok} ok, {res.n_failed} failed{rejected}, {res.n_skipped} skipped (same inputs done earlier)"
              f"{changed}; "
              f"{res.patients_per_minute:.1f} patients/min on {res.engine}; table {res.table_path}", file=sys.stderr)
    # 0: every patient has a result; 3: the run finished but some patients failed (each recorded with its error)
    return 0 if ok else EXIT_FAILED_PATIENTS
