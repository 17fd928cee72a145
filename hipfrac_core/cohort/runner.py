"""Run a per-patient function over a cohort on Dask: resumable by content, failure-tolerant, with progress.

Design
------
* The unit of work is one manifest row.  ``func(row) -> dict`` returns
  ``{"row": {flat numbers}, "record": {JSON}}`` (see
  :func:`hipfrac_core.cohort.worker.assess_manifest_row`); the runner wraps it
  in :func:`safe_call`, which never raises: an exception becomes a result with
  ``status = "error"``, the error text, its kind (``"refused"`` for an input
  hipfrac cannot use, ``"bug"`` for anything else) and the traceback.
* Results come back to the client (the only writer), which writes
  ``patients/<patient_id>.json`` atomically as each patient finishes, so a
  run killed at any moment leaves only complete per-patient files.
* Resume by content: before dispatch the client computes each row's case
  inputs and hash (:func:`hipfrac_core.cohort.worker.row_case_inputs`: the
  image files' SHA-256, the patient parameters, the options -- no image is
  decoded).  A patient is skipped only when its JSON holds a result with
  the *same* case hash and ``status == "ok"`` (or ``"error"``, unless
  ``retry_failed``).  A changed manifest row or a replaced image re-runs
  the patient, and the progress output says why ("P007: re-run: hip image
  changed").  A row whose inputs cannot be read (a missing image) is
  recorded as a failure without being dispatched.  The results table
  (``results.csv`` or ``.parquet``) is rebuilt from the per-patient files
  at the end of every run, in manifest order, with each patient's
  ``case_hash``.
* Engines: ``workers=0`` runs in-process (no Dask, for debugging and as the
  1-worker baseline); ``workers=N`` starts a ``LocalCluster`` of N
  single-threaded workers (processes by default); ``scheduler="tcp://..."``
  connects to an existing Dask scheduler (a hospital cluster), whose workers
  and the client must both see the image paths.  A worker that dies takes
  only its patient down (recorded as an error).
* Segmentation reviews (``store=``, ``hipfrac cohort --db``): the client
  looks up each row's newest review in the case store before dispatch
  (:mod:`hipfrac_core.cohort.reviews`).  A corrected scan is assessed with
  the review's corrections; a rejected one is not assessed and is recorded
  with ``status = "rejected"`` and the reason (not a failure).  The
  decision is part of the row's case inputs, so a re-run after new reviews
  re-runs exactly the patients whose decision changed.  Each result carries
  a ``qa_review`` block; each newly computed successful assessment joins
  the patient's history in the store (once per case hash).

>>> import tempfile
>>> rows = [ManifestRow(patient_id=f"P{i}", hip="h.dcm", sex="female", height_m=1.6, mass_kg=50.0 + 10 * i)
...         for i in range(3)]
>>> def bmi(row):
...     if row.mass_kg > 65:
...         raise ValueError("too heavy for this toy")
...     return {"row": {"bmi_kg_m2": row.mass_kg / row.height_m**2}}
>>> with tempfile.TemporaryDirectory() as d:
...     run = run_cohort(rows, d, func=bmi, workers=0, progress=False)
...     again = run_cohort(rows, d, func=bmi, workers=0, progress=False)
>>> run.n_ok, run.n_failed, again.n_skipped, list(run.table.status)
(2, 1, 3, ['ok', 'ok', 'error'])
"""
from __future__ import annotations

import functools
import json
import os
import socket
import sys
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Mapping

import pandas as pd

from hipfrac_core.case import case_hash
from hipfrac_core.cohort import reviews
from hipfrac_core.cohort.manifest import ManifestRow
from hipfrac_core.errors import HipfracError, InputError
from hipfrac_core.io_utils import atomic_write_bytes, atomic_write_text, safe_join

__all__ = ["CohortRun", "run_cohort", "safe_call", "load_results", "patient_json_path", "manifest_case_inputs",
           "FORMATS"]

FORMATS = ("csv", "parquet")
#: Exceptions that mean "this patient's input cannot be used" (anything else is a bug and is labelled so).
_REFUSALS = (HipfracError, OSError)


@dataclass(frozen=True)
class CohortRun:
    """Summary of one (possibly resumed) cohort run.

    ``reruns`` maps the ID of each patient that had an earlier result for
    other inputs to the reason it was run again ("hip image changed").
    ``n_rejected``: patients whose segmentation a reviewer rejected (not
    assessed, not failures; also counted in ``n_skipped`` when their
    rejection was recorded by an earlier run).
    """

    out_dir: Path
    table_path: Path
    n_total: int
    n_ok: int
    n_failed: int
    n_skipped: int
    n_run: int
    elapsed_s: float
    engine: str
    table: pd.DataFrame
    reruns: Mapping[str, str] = field(default_factory=dict)
    n_rejected: int = 0

    @property
    def patients_per_minute(self) -> float:
        return 60.0 * self.n_run / self.elapsed_s if self.elapsed_s > 0 else float("nan")

    def to_dict(self) -> dict:
        return {"out_dir": str(self.out_dir), "table": str(self.table_path), "n_total": self.n_total,
                "n_ok": self.n_ok, "n_failed": self.n_failed, "n_skipped": self.n_skipped,
                "n_run": self.n_run, "n_rejected": self.n_rejected, "n_changed": len(self.reruns),
                "elapsed_s": self.elapsed_s,
                "engine": self.engine, "patients_per_minute": self.patients_per_minute}


def _error_result(row: ManifestRow, e: BaseException, *, run_token: str, elapsed_s: float | None,
                  tb: str | None) -> dict:
    return {"status": "error", "error": f"{type(e).__name__}: {e}",
            "error_kind": "refused" if isinstance(e, _REFUSALS) else "bug", "traceback": tb, "row": {},
            "record": None, "patient_id": row.patient_id, "elapsed_s": elapsed_s, "run_token": run_token,
            "manifest": row.to_dict()}


def safe_call(func: Callable[[ManifestRow], dict], row: ManifestRow, run_token: str = "") -> dict:
    """``func(row)`` as a result dict that never raises (errors are recorded, not thrown)."""
    t0 = time.perf_counter()
    try:
        out = func(row)
    except BaseException as e:  # noqa: BLE001 -- a failing patient must never stop the run
        if isinstance(e, (KeyboardInterrupt, SystemExit)):
            raise
        return _error_result(row, e, run_token=run_token, elapsed_s=time.perf_counter() - t0,
                             tb=traceback.format_exc())
    return {"status": "ok", "error": None, "row": dict(out.get("row", {})), "record": out.get("record"),
            "patient_id": row.patient_id, "elapsed_s": time.perf_counter() - t0, "run_token": run_token,
            "manifest": row.to_dict()}


def manifest_case_inputs(row: ManifestRow, base_dir=None) -> dict:
    """Case inputs of a custom per-patient function: its manifest row, less the ID (which changes no number).

    With ``base_dir`` the image paths are taken relative to it (the
    manifest's folder), so moving the whole cohort folder keeps the hashes.
    """
    d = row.to_dict()
    d.pop("patient_id")
    if base_dir is not None:
        for k in ("hip", "whole_body"):
            if d.get(k):
                d[k] = relative_path(d[k], base_dir)
    return {"patient": d}


# -- paths in the records: relative to the manifest's folder unless asked --------------------------------
def relative_path(path: str, base_dir) -> str:
    """``path`` relative to ``base_dir`` (the file name alone when there is no relative path, e.g. another drive).

    >>> relative_path("/data/study/img/P1_hip.dcm", "/data/study")
    'img/P1_hip.dcm'
    """
    try:
        return os.path.relpath(os.path.abspath(path), os.path.abspath(base_dir))
    except ValueError:
        return os.path.basename(path)


def default_manifest_dir(rows: Iterable[ManifestRow]) -> Path:
    """The folder the records' paths are relative to when the caller names none: the images' common folder."""
    dirs = [os.path.dirname(os.path.abspath(p)) for r in rows for p in (r.hip, r.whole_body) if p]
    if not dirs:
        return Path.cwd()
    try:
        return Path(os.path.commonpath(dirs))
    except ValueError:  # different drives
        return Path(dirs[0])


def _path_replacer(row: ManifestRow, base_dir) -> Callable:
    """A function that rewrites every absolute image path of ``row`` in a JSON-like object to its relative form.

    It reaches the manifest copy, the assessment record and any message or
    traceback that quotes the path (a file name can hold a patient's name,
    and the folders above it often do).
    """
    subs = {}
    for p in (row.hip, row.whole_body):
        if p:
            rel = relative_path(p, base_dir)
            for form in {p, os.path.abspath(p), os.path.realpath(p)}:
                if form != rel:
                    subs[form] = rel
    order = sorted(subs, key=len, reverse=True)

    def fix(obj):
        if isinstance(obj, str):
            for a in order:
                if a in obj:
                    obj = obj.replace(a, subs[a])
            return obj
        if isinstance(obj, dict):
            return {k: fix(v) for k, v in obj.items()}
        if isinstance(obj, (list, tuple)):
            return [fix(v) for v in obj]
        return obj

    return fix if order else (lambda obj: obj)


def patient_json_path(out_dir, patient_id: str) -> Path:
    return safe_join(Path(out_dir) / "patients", f"{patient_id}.json")


def _read_previous(path: Path) -> dict | None:
    """The earlier result in ``path``, or None (missing, or not a result hipfrac wrote)."""
    try:
        prev = json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    return prev if isinstance(prev, dict) else None


def _write_result(out_dir: Path, res: dict) -> None:
    from hipfrac_core.io_utils import to_jsonable

    atomic_write_text(patient_json_path(out_dir, res["patient_id"]),
                      json.dumps(to_jsonable(res), indent=1, sort_keys=False))


def _flat_row(res: dict) -> dict:
    m = res.get("manifest") or {}
    row = {"patient_id": res.get("patient_id"), "hip": m.get("hip"), "whole_body": m.get("whole_body"),
           "status": res.get("status"), "error": res.get("error"),
           "error_kind": res.get("error_kind"), "case_hash": res.get("case_hash"),
           "sex": m.get("sex"), "age_years": m.get("age_years"), "height_m": m.get("height_m"),
           "mass_kg": m.get("mass_kg"), "fracture": m.get("fracture")}
    if "reason" in res:  # a rejected scan: why it has no numbers
        row["reason"] = res["reason"]
    if "qa_review" in res:  # a run with a case store (--db): the review decision it used
        qa = res["qa_review"] or {}
        row["qa_review_status"], row["qa_review_item"] = qa.get("status"), qa.get("item")
    row.update(res.get("row") or {})
    row["elapsed_s"] = res.get("elapsed_s")
    return row


def load_results(out_dir, rows: Iterable[ManifestRow] | None = None) -> pd.DataFrame:
    """The results table from ``out_dir/patients/*.json`` (manifest order when ``rows`` is given)."""
    pdir = Path(out_dir) / "patients"
    if rows is not None:
        paths = [patient_json_path(out_dir, r.patient_id) for r in rows]
        paths = [p for p in paths if p.exists()]
    else:
        paths = sorted(pdir.glob("*.json"))
    recs = []
    for p in paths:
        try:
            recs.append(_flat_row(json.loads(p.read_text())))
        except json.JSONDecodeError:
            continue  # cannot happen with atomic writes; tolerate foreign files
    from hipfrac_core.cohort.tables import COLUMNS

    df = pd.DataFrame(recs)
    cols = [c for c in COLUMNS if c in df] + [c for c in df if c not in COLUMNS]
    return df[cols] if len(df) else pd.DataFrame(columns=list(COLUMNS))


def _write_table(df: pd.DataFrame, out_dir: Path, fmt: str) -> Path:
    if fmt == "csv":
        return atomic_write_text(safe_join(out_dir, "results.csv"), df.to_csv(index=False))
    import io

    buf = io.BytesIO()
    df.to_parquet(buf, index=False)
    return atomic_write_bytes(safe_join(out_dir, "results.parquet"), buf.getvalue())


def _check_format(fmt: str) -> None:
    if fmt not in FORMATS:
        raise InputError(f"format must be one of {FORMATS}, got {fmt!r}")
    if fmt == "parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            try:
                import fastparquet  # noqa: F401
            except ImportError:
                raise InputError("--format parquet needs pyarrow or fastparquet installed "
                                 "(pip install pyarrow); use --format csv") from None


@dataclass(frozen=True)
class _Plan:
    """What the client decided for one row before dispatch."""

    row: ManifestRow
    # "skip", "run", "refuse" (inputs unreadable: recorded as a failure, not dispatched) or "reject" (a reviewer
    # rejected the segmentation: recorded, not dispatched)
    action: str
    case_hash: str | None = None
    case_inputs: dict | None = None
    reason: str | None = None  # why a row with an earlier result runs again
    error: BaseException | None = None
    decision: reviews.ReviewDecision | None = None
    corrections: tuple = ()  # the corrected review's, for the per-patient function


def _plan_row(row: ManifestRow, out: Path, case_inputs: Callable[[ManifestRow], dict],
              skip_status: set[str], stored_manifest: dict, store=None) -> _Plan:
    prev = _read_previous(patient_json_path(out, row.patient_id))
    try:
        inputs = case_inputs(row)
    except _REFUSALS as e:
        # The same unreadable inputs as last time (same row, still failing): keep that failure, as for any failure.
        if ("error" in skip_status and prev is not None and prev.get("status") == "error"
                and prev.get("case_hash") is None and prev.get("manifest") == stored_manifest):
            return _Plan(row, "skip")
        return _Plan(row, "refuse", error=e)
    decision, corrections = None, ()
    if store is not None:
        try:  # a review the run cannot use (a malformed correction) is refused afresh each run: it may be fixed
            decision = reviews.row_decision(store, row.patient_id, inputs["images"]["hip"]["sha256"])
            corrections = decision.corrections() if decision is not None else ()
        except _REFUSALS as e:
            return _Plan(row, "refuse", error=e, decision=decision)
        inputs = reviews.with_decision(inputs, decision)
    action = "reject" if decision is not None and decision.rejected else "run"
    plan = functools.partial(_Plan, row, case_inputs=inputs, decision=decision, corrections=corrections)
    chash = case_hash(inputs)
    if prev is None:
        return plan(action, chash)
    if prev.get("case_hash") == chash:
        return plan("skip" if prev.get("status") in skip_status else action, chash)
    if prev.get("case_inputs"):
        reason = reviews.explain_row_difference(prev["case_inputs"], inputs)
    elif prev.get("status") == "error" and "case_hash" in prev:
        reason = "its inputs could not be read last time"
    else:
        reason = "the earlier result has no case hash (written by an older hipfrac)"
    return plan(action, chash, reason=reason)


def run_cohort(rows: list[ManifestRow], out_dir, *, func: Callable[[ManifestRow], dict] | None = None,
               options=None, case_inputs: Callable[[ManifestRow], dict] | None = None,
               workers: int = 2, scheduler: str | None = None, processes: bool = True,
               fmt: str = "csv", retry_failed: bool = False, progress: bool = True,
               on_result: Callable[[dict], None] | None = None, manifest_dir=None,
               include_paths: bool = False, scheduler_timeout_s: float = 20.0, store=None) -> CohortRun:
    """Run ``func`` over ``rows``, writing per-patient JSON and the results table under ``out_dir``.

    Parameters
    ----------
    rows : list of ManifestRow
    out_dir : path
        Created if needed; ``patients/`` and ``results.<fmt>`` go inside.
    func : callable, optional
        Per-patient function; default
        :func:`hipfrac_core.cohort.worker.assess_manifest_row` with ``options``.
        Must be picklable for process workers.
    options : AssessOptions, optional
        Options of the default ``func`` (and of its case inputs); a custom
        ``func`` carries its own.
    case_inputs : callable, optional
        ``case_inputs(row) -> dict``: what names a row's case (resume
        compares its hash).  Default: the row's
        :func:`~hipfrac_core.cohort.worker.row_case_inputs` with ``options``
        for the default ``func``, :func:`manifest_case_inputs` for a custom
        one.  It runs in the client, so it must be cheap (hash files, do not
        decode them).
    workers : int
        0 = in-process sequential; N >= 1 = LocalCluster with N workers.
    scheduler : str, optional
        Address of an existing Dask scheduler (overrides ``workers``).
    processes : bool
        LocalCluster workers as processes (True) or threads (False).
    retry_failed : bool
        Re-run patients whose earlier run (with the same inputs) failed.
    on_result : callable, optional
        Called in the client with each new result dict, after it is written.
    manifest_dir : path, optional
        The manifest's folder: the per-patient JSON, the results table and
        the failure lines give image paths relative to it (default: the
        images' common folder).  A file name can hold a patient's name.
    include_paths : bool
        Store the absolute image paths instead (opt-in).
    scheduler_timeout_s : float
        How long to try to reach ``scheduler``.
    store : hipfrac_core.store.Store, optional
        The case store whose segmentation reviews decide each row (see
        module doc; only with the default ``func``).  The client is its
        only user; the caller opens and closes it.

    Raises
    ------
    InputError
        A bad ``fmt`` or ``workers``.
    OSError
        ``out_dir`` cannot be written, or the scheduler cannot be reached
        (``ConnectionError``, checked before anything is created).
    """
    _check_format(fmt)
    if scheduler is None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 0):
        raise InputError(f"workers must be an integer >= 0 (0 = in-process), got {workers!r}")
    from hipfrac_core.cohort import worker

    if func is None:
        func = functools.partial(worker.assess_manifest_row, options=options, include_paths=include_paths)
        if case_inputs is None:
            case_inputs = functools.partial(worker.row_case_inputs, options=options)
    elif options is not None:
        raise TypeError("options= configures the default per-patient function; a custom func carries its own")
    elif store is not None:
        raise TypeError("store= gives the default per-patient function its review corrections; a custom func "
                        "cannot take them")
    base = Path(manifest_dir) if manifest_dir is not None else default_manifest_dir(rows)
    if case_inputs is None:
        case_inputs = functools.partial(manifest_case_inputs, base_dir=base)
    out = Path(out_dir)
    # An unreachable scheduler is a refusal: found before anything is created, so the folder stays as it was.
    client = _connect_scheduler(scheduler, scheduler_timeout_s) if scheduler is not None else None
    try:
        return _run(rows, out, func, case_inputs, client=client, workers=workers, scheduler=scheduler,
                    processes=processes, fmt=fmt, retry_failed=retry_failed, progress=progress,
                    on_result=on_result, base=base, include_paths=include_paths, store=store)
    finally:
        if client is not None:
            client.close()


def _connect_scheduler(address: str, timeout_s: float):
    """A Dask client of the scheduler at ``address``; ``ConnectionError`` (one line) when it cannot be reached."""
    from urllib.parse import urlsplit

    if not isinstance(address, str) or "://" not in address:
        raise InputError(f"--scheduler must be an address like tcp://HOST:PORT, got {address!r}")
    u = urlsplit(address)
    if u.scheme == "tcp":
        try:
            host, port = u.hostname, u.port
        except ValueError:
            host = port = None
        if not host or port is None:
            raise InputError(f"--scheduler must be an address like tcp://HOST:PORT, got {address!r}")
        try:  # a refused connection is known at once; Dask itself would retry until its timeout
            socket.create_connection((host, port), timeout=min(timeout_s, 10.0)).close()
        except OSError as e:
            why = e.strerror or str(e) or type(e).__name__
            raise ConnectionError(f"cannot reach the Dask scheduler at {address} ({why}); check that it runs and "
                                  "that the address is right") from None
    from dask.distributed import Client

    try:
        return Client(address, timeout=f"{timeout_s}s")
    except (OSError, TimeoutError) as e:
        raise ConnectionError(f"cannot reach the Dask scheduler at {address} ({str(e).splitlines()[0] if str(e) else type(e).__name__}); "
                              "check that it runs and that the address is right") from None


def _rejected_result(row: ManifestRow, decision: reviews.ReviewDecision, *, run_token: str) -> dict:
    """The result of a patient whose segmentation a reviewer rejected: not assessed, with the reason."""
    return {"status": "rejected", "error": None, "error_kind": None, "reason": decision.rejection_reason(),
            "traceback": None, "row": {}, "record": None, "patient_id": row.patient_id, "elapsed_s": 0.0,
            "run_token": run_token, "manifest": row.to_dict()}


def _computed_case(plan: _Plan, rec) -> tuple[str | None, dict | None]:
    """The row's case hash and inputs of what was computed, or (None, None) when it is the planned case.

    ``assess`` hashes its own inputs, which are the row's without the review
    status (:func:`~hipfrac_core.cohort.reviews.assessment_inputs`).
    """
    ran = rec.get("case_hash") if isinstance(rec, dict) else None
    if ran is None or plan.case_inputs is None:
        return None, None
    planned = plan.case_hash
    if reviews.REVIEW_PART in plan.case_inputs:
        planned = case_hash(reviews.assessment_inputs(plan.case_inputs))
    if ran == planned:
        return None, None
    inputs = rec.get("case_inputs")
    if isinstance(inputs, dict) and reviews.REVIEW_PART in plan.case_inputs:
        inputs = {**inputs, reviews.REVIEW_PART: plan.case_inputs[reviews.REVIEW_PART]}
        return case_hash(inputs), inputs
    return ran, inputs


def _run(rows, out: Path, func, case_inputs, *, client, workers, scheduler, processes, fmt, retry_failed, progress,
         on_result, base, include_paths, store) -> CohortRun:
    (out / "patients").mkdir(parents=True, exist_ok=True)
    # stored: relative paths unless include_paths; shown on stderr: always relative (logs outlive the run)
    shown = {r.patient_id: _path_replacer(r, base) for r in rows}
    fixers = {r.patient_id: (lambda o: o) if include_paths else shown[r.patient_id] for r in rows}
    # a recorded rejection stands until the review changes (it is a decision, not a failure to retry)
    skip_status = {"ok", "rejected"} if retry_failed else {"ok", "error", "rejected"}
    token = uuid.uuid4().hex[:12]
    t0 = time.perf_counter()  # the client's hashing is part of the run's cost, so it is inside the timing
    plans = [_plan_row(r, out, case_inputs, skip_status, fixers[r.patient_id](r.to_dict()), store) for r in rows]
    todo = [p for p in plans if p.action == "run"]
    refused = [p for p in plans if p.action == "refuse"]
    rejected = [p for p in plans if p.action == "reject"]
    n_run = len(todo) + len(refused)
    by_id = {p.row.patient_id: p for p in plans}
    reruns = {p.row.patient_id: p.reason for p in plans if p.action in ("run", "reject") and p.reason}
    from tqdm import tqdm

    bar = tqdm(total=n_run + len(rejected), file=sys.stderr, disable=not progress, unit="patient", desc="cohort")
    for pid, why in reruns.items():
        bar.write(f"{pid}: re-run: {why}", file=sys.stderr)

    def done(res: dict) -> None:
        plan = by_id[res["patient_id"]]
        rec = res.get("record")
        ran, ran_inputs = _computed_case(plan, rec)
        if ran is not None:
            # An image was replaced while the patient ran: record the case that was computed.
            res.update(case_hash=ran, case_inputs=ran_inputs)
            bar.write(f"{res['patient_id']}: its inputs changed while it ran; the result is for the inputs "
                      "it read", file=sys.stderr)
        else:
            res.update(case_hash=plan.case_hash, case_inputs=plan.case_inputs)
        if store is not None:
            qa = plan.decision.to_dict() if plan.decision is not None else None
            res["qa_review"] = qa
            if isinstance(rec, dict):
                rec["qa_review"] = qa
        res = fixers[res["patient_id"]](res)
        if store is not None and res["status"] == "ok" and isinstance(res.get("record"), dict):
            # before the JSON: a store that fails here leaves the patient to run again, not missing from history
            reviews.record_in_history(store, res["patient_id"], res["record"])
        _write_result(out, res)
        if on_result is not None:
            on_result(res)
        bar.update(1)
        if res["status"] == "rejected":
            bar.write(f"{res['patient_id']}: not assessed: {res['reason']}", file=sys.stderr)
        elif res["status"] != "ok":
            what = "unexpected error (a bug; the traceback is in its patient JSON)" \
                if res.get("error_kind") == "bug" else "failed"
            bar.write(f"patient {res['patient_id']}: {what}: {shown[res['patient_id']](res['error'])}",
                      file=sys.stderr)

    engine = "in-process"
    try:
        for p in refused:
            done(_error_result(p.row, p.error, run_token=token, elapsed_s=0.0, tb=None))
        for p in rejected:
            done(_rejected_result(p.row, p.decision, run_token=token))
        rows_todo = [p.row for p in todo]
        # a corrected review's corrections travel with its row's function (the store stays in the client)
        funcs = [functools.partial(func, corrections=p.corrections) if p.corrections else func for p in todo]
        if rows_todo and scheduler is None and workers == 0:
            for f, r in zip(funcs, rows_todo):
                done(safe_call(f, r, token))
        elif rows_todo:
            engine = _run_dask(rows_todo, funcs, token, done, workers=workers, client=client, scheduler=scheduler,
                               processes=processes)
    finally:
        bar.close()
        elapsed = time.perf_counter() - t0
        df = load_results(out, rows)
        table_path = _write_table(df, out, fmt)
    n_ok = int((df["status"] == "ok").sum()) if len(df) else 0
    n_failed = int((df["status"] == "error").sum()) if len(df) else 0
    n_rejected = int((df["status"] == "rejected").sum()) if len(df) else 0
    n_skipped = len(rows) - n_run - len(rejected)
    return CohortRun(out, table_path, len(rows), n_ok, n_failed, n_skipped, n_run, elapsed, engine, df,
                     reruns, n_rejected)


def _run_dask(todo, funcs, token, done, *, workers: int, client, scheduler: str | None, processes: bool) -> str:
    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    own_client = client is None
    if client is not None:
        engine = f"dask scheduler {scheduler}"
    else:
        import dask

        # Dask's default MALLOC_TRIM_THRESHOLD_=65536 for worker processes made each assessment about
        # 1.7x slower here (the image and FE steps allocate and free many MB-sized arrays); unset it.
        with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=processes,
                                   dashboard_address=None, silence_logs=40)
        client = Client(cluster)
        engine = f"dask LocalCluster({workers} {'processes' if processes else 'threads'})"
    try:
        keys = [f"patient-{r.patient_id}-{token}" for r in todo]
        futures = client.map(safe_call, funcs, todo, [token] * len(todo), key=keys, pure=False)
        by_key = {f.key: r for f, r in zip(futures, todo)}
        for fut in as_completed(futures):
            try:
                res = fut.result()
            except Exception as e:  # noqa: BLE001 -- worker died / task lost: record, continue
                res = _error_result(by_key[fut.key], e, run_token=token, elapsed_s=None, tb=None)
                res["error_kind"] = "worker"
            done(res)
            fut.release()
    finally:
        if own_client:
            client.close()
        if cluster is not None:
            cluster.close()
    return engine
