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
* Resume by content: before dispatch the client builds each row's
  :class:`~hipfrac_core.case.CaseInputs`
  (:func:`~hipfrac_core.cohort.worker.row_case`: the image files' SHA-256,
  the patient parameters, the options, a review's corrections -- no image
  is decoded) and takes its inputs and hash.  A patient is skipped only
  when its JSON holds a result with the *same* case hash and ``status == "ok"`` (or ``"error"``, unless
  ``retry_failed``).  A changed manifest row or a replaced image re-runs
  the patient, and the progress output says why ("P007: re-run: hip image
  changed").  A row whose inputs cannot be read (a missing image) is
  recorded as a failure without being dispatched.  The results table
  (``results.csv`` or ``.parquet``) is rebuilt from the per-patient files
  at the end of every run, in manifest order, with each patient's
  ``case_hash``.
* Engines (:mod:`hipfrac_core.parallel`, the one executor): ``workers=0``
  runs in-process (no Dask, for debugging and as the 1-worker baseline);
  ``workers=N`` starts a ``LocalCluster`` of N single-threaded workers
  (processes by default) when the first patient is dispatched;
  ``scheduler="tcp://..."`` connects to an existing Dask scheduler (a
  hospital cluster), whose workers and the client must both see the image
  paths.  A worker that dies takes only its patient down (recorded with
  ``error_kind = "worker"``).
* Settings: how and where a run goes (engine, table format, retries,
  progress, paths) are one frozen :class:`CohortConfig`; ``run_cohort``
  also takes each of its settings as a keyword (``workers=2``, ``fmt=...``).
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

import dataclasses
import functools
import json
import os
import sys
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable, Mapping

from hipfrac_core.cohort import reviews
from hipfrac_core.cohort.manifest import ManifestRow
from hipfrac_core.cohort.resume import _REFUSALS, _Plan, _plan_row, patient_json_path
from hipfrac_core.cohort.worker import row_case
from hipfrac_core.errors import InputError
from hipfrac_core.io_utils import atomic_write_bytes, atomic_write_text, safe_join
from hipfrac_core.parallel import Engine, Executor, TaskResult

if TYPE_CHECKING:  # pandas only where the table is built: a worker process unpickling safe_call needs none of it
    import pandas as pd

__all__ = ["CohortConfig", "CohortRun", "run_cohort", "safe_call", "load_results", "patient_json_path",
           "manifest_case_inputs", "path_placeholder", "FORMATS"]

FORMATS = ("csv", "parquet")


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
    refused = isinstance(e, _REFUSALS)
    # a refusal is the core's one line for a reader; only a bug names its exception class
    error = str(e) if refused else f"internal error (a bug in hipfrac): {type(e).__name__}: {e}"
    return {"status": "error", "error": error,
            "error_kind": "refused" if refused else "bug", "traceback": tb, "row": {},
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


def path_placeholder(role: str) -> str:
    """What stands for a row's image path in a cohort's files and progress lines.

    >>> path_placeholder("hip")
    '<hip image>'
    """
    return f"<{role} image>"


def _path_replacer(row: ManifestRow, base_dir) -> Callable:
    """A function that replaces every form of ``row``'s image paths in a JSON-like object by a placeholder.

    A file or folder name can hold a patient's name (``DOE_JANE_19440101/hip.dcm``),
    so the cohort's files name a patient only by the manifest's ``patient_id``.
    It reaches the manifest copy, the case inputs, the assessment record and
    any message or traceback that quotes the path -- absolute, resolved, or
    relative to the manifest's folder or to the current folder.
    """
    subs = {}
    for role in ("hip", "whole_body"):
        p = getattr(row, role)
        if p:
            for form in {p, os.path.abspath(p), os.path.realpath(p), relative_path(p, base_dir),
                         relative_path(p, os.getcwd())}:
                subs[form] = path_placeholder(role)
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


def _write_result(out_dir: Path, res: dict) -> None:
    from hipfrac_core.io_utils import to_jsonable

    # the record holds the patient ID (and any DICOM identifiers): owner only
    atomic_write_text(patient_json_path(out_dir, res["patient_id"]),
                      json.dumps(to_jsonable(res), indent=1, sort_keys=False), private=True)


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
    import pandas as pd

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
        from hipfrac_core.csv_out import frame_csv_bytes

        return atomic_write_bytes(safe_join(out_dir, "results.csv"), frame_csv_bytes(df), private=True)
    import io

    buf = io.BytesIO()
    df.to_parquet(buf, index=False)
    # one row per patient_id: owner only, as the per-patient files
    return atomic_write_bytes(safe_join(out_dir, "results.parquet"), buf.getvalue(), private=True)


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


#: ``run_cohort`` keywords that are :class:`~hipfrac_core.parallel.Engine` fields (under another name for one).
_ENGINE_KEYWORDS = {"workers": "workers", "scheduler": "scheduler", "processes": "processes",
                    "scheduler_timeout_s": "timeout_s"}


@dataclass(frozen=True)
class CohortConfig:
    """How and where a cohort run goes; what it computes (``func``, ``options``, ``store``) is not here.

    Parameters
    ----------
    engine : Engine
        Where the patients run (:class:`hipfrac_core.parallel.Engine`:
        ``workers``, ``scheduler``, ``processes``, ``timeout_s``).
    fmt : {"csv", "parquet"}
        Format of the results table.
    retry_failed : bool
        Re-run patients whose earlier run (with the same inputs) failed.
    progress : bool
        A progress bar and one line per failure on stderr.
    manifest_dir : path, optional
        The manifest's folder: a custom function's case inputs take image
        paths relative to it, so moving the cohort keeps the hashes
        (default: the images' common folder).
    include_paths : bool
        Store the absolute image paths in the per-patient JSON and the
        results table (opt-in).  By default no form of a path is stored or
        printed: a file or folder name can hold a patient's name, so it is
        ``<hip image>`` / ``<whole_body image>`` (:func:`path_placeholder`).

    Raises
    ------
    InputError
        An unknown ``fmt`` (or parquet without a parquet library).

    >>> CohortConfig().with_settings(workers=0, fmt="parquet").engine.label
    'in-process'
    """

    engine: Engine = field(default_factory=Engine)
    fmt: str = "csv"
    retry_failed: bool = False
    progress: bool = True
    manifest_dir: str | os.PathLike | None = None
    include_paths: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.engine, Engine):
            raise TypeError(f"engine must be a hipfrac_core.parallel.Engine, got {type(self.engine).__name__}")
        _check_format(self.fmt)

    def with_settings(self, **settings: Any) -> "CohortConfig":
        """This configuration with some settings changed, by ``run_cohort``'s keyword names.

        ``workers``, ``scheduler``, ``processes`` and ``scheduler_timeout_s``
        change the engine; ``fmt``, ``retry_failed``, ``progress``,
        ``manifest_dir`` and ``include_paths`` the fields of that name.

        Raises
        ------
        TypeError
            A name that is none of these.
        """
        engine = {_ENGINE_KEYWORDS[k]: settings.pop(k) for k in list(settings) if k in _ENGINE_KEYWORDS}
        own = {f.name for f in dataclasses.fields(self)} - {"engine"}
        unknown = sorted(set(settings) - own)
        if unknown:
            raise TypeError(f"run_cohort() got an unexpected keyword argument {unknown[0]!r}")
        new_engine = dataclasses.replace(self.engine, **engine) if engine else self.engine
        return dataclasses.replace(self, engine=new_engine, **settings)


def run_cohort(rows: list[ManifestRow], out_dir: str | os.PathLike, config: CohortConfig | None = None, *,
               func: Callable[[ManifestRow], dict] | None = None, options=None,
               case_inputs: Callable[[ManifestRow], dict] | None = None, store=None,
               on_result: Callable[[dict], None] | None = None, **settings: Any) -> CohortRun:
    """Run ``func`` over ``rows``, writing per-patient JSON and the results table under ``out_dir``.

    Parameters
    ----------
    rows : list of ManifestRow
    out_dir : path
        Created if needed; ``patients/`` and ``results.<fmt>`` go inside.
    config : CohortConfig, optional
        Engine, table format, retries, progress and paths (default
        :class:`CohortConfig`'s defaults: 2 worker processes, CSV).
    func : callable, optional
        Per-patient function; default
        :func:`hipfrac_core.cohort.worker.assess_manifest_row` with ``options``.
        Must be picklable for process workers.
    options : AssessOptions, optional
        Options of the default ``func`` (and of its case inputs); a custom
        ``func`` carries its own.
    case_inputs : callable, optional
        ``case_inputs(row) -> dict``: what names a row of a custom ``func``
        (resume compares its hash); default :func:`manifest_case_inputs`.
        It runs in the client, so it must be cheap (hash files, do not
        decode them).  The default ``func``'s rows are named by their
        :func:`~hipfrac_core.cohort.worker.row_case`.
    store : hipfrac_core.store.Store, optional
        The case store whose segmentation reviews decide each row (see
        module doc; only with the default ``func``).  The client is its
        only user; the caller opens and closes it.
    on_result : callable, optional
        Called in the client with each new result dict, after it is written.
    **settings
        Any :meth:`CohortConfig.with_settings` keyword, overriding
        ``config``: ``workers`` (0 = in-process, N = LocalCluster of N),
        ``scheduler`` (an existing Dask scheduler's address; overrides
        ``workers``), ``processes``, ``scheduler_timeout_s``, ``fmt``,
        ``retry_failed``, ``progress``, ``manifest_dir``, ``include_paths``.

    Raises
    ------
    InputError
        A bad ``fmt`` or ``workers``.
    TypeError
        An unknown setting, or ``options``/``store`` with a custom ``func``.
    OSError
        ``out_dir`` cannot be written, or the scheduler cannot be reached
        (``ConnectionError``, checked before anything is created).
    """
    cfg = (config if config is not None else CohortConfig()).with_settings(**settings)
    from hipfrac_core.cohort import worker

    base = Path(cfg.manifest_dir) if cfg.manifest_dir is not None else default_manifest_dir(rows)
    identity: Callable[[ManifestRow], Any]
    if func is None:
        if case_inputs is not None:
            raise TypeError("case_inputs= names the rows of a custom func; the default one's are its row_case")
        func = functools.partial(worker.assess_manifest_row, options=options, include_paths=cfg.include_paths)
        identity = functools.partial(row_case, options=options)
    elif options is not None:
        raise TypeError("options= configures the default per-patient function; a custom func carries its own")
    elif store is not None:
        raise TypeError("store= gives the default per-patient function its review corrections; a custom func "
                        "cannot take them")
    else:
        identity = case_inputs if case_inputs is not None else functools.partial(manifest_case_inputs, base_dir=base)
    from hipfrac_core.report.publish import refuse_link

    refuse_link(out_dir)  # a link as --out: refused before anything is written through it
    # An unreachable scheduler is a refusal: found on entering, before anything is created.
    with Executor(cfg.engine) as executor:
        return _run(rows, Path(out_dir), func, identity, executor, cfg, base=base, on_result=on_result, store=store)


def _rejected_result(row: ManifestRow, decision: reviews.ReviewDecision, *, run_token: str) -> dict:
    """The result of a patient whose segmentation a reviewer rejected: not assessed, with the reason."""
    return {"status": "rejected", "error": None, "error_kind": None, "reason": decision.rejection_reason(),
            "traceback": None, "row": {}, "record": None, "patient_id": row.patient_id, "elapsed_s": 0.0,
            "run_token": run_token, "manifest": row.to_dict()}


def _failed_task(row: ManifestRow, res: TaskResult, *, run_token: str) -> dict:
    """The result of a patient whose task did not come back (``safe_call`` itself never raises)."""
    assert res.error is not None  # a task that did not come back has its error
    if res.lost:  # the worker died or the task was lost: an infrastructure failure, not this patient's input
        out = _error_result(row, res.error, run_token=run_token, elapsed_s=None, tb=None)
        out["error_kind"] = "worker"
        return out
    tb = "".join(traceback.format_exception(res.error))
    out = _error_result(row, res.error, run_token=run_token, elapsed_s=None, tb=tb)
    out["error_kind"] = "bug"  # safe_call records every error of the function: this one is outside it
    return out


def _computed_case(plan: _Plan, rec: Any) -> tuple[str | None, Mapping | None]:
    """The row's hash and inputs of what was computed, or (None, None) when it is the planned case.

    ``assess`` records its case's own hash and inputs
    (:attr:`RowCase.case_hash <hipfrac_core.cohort.reviews.RowCase>`); they
    differ from the plan's when an image was replaced while the patient ran.
    """
    ran = rec.get("case_hash") if isinstance(rec, dict) else None
    if ran is None or plan.case is None or ran == plan.case.case_hash:
        return None, None
    inputs = rec.get("case_inputs")
    if not isinstance(inputs, dict):
        return ran, inputs
    computed = reviews.RowCase(inputs, ran, plan.decision)
    return computed.hash, computed.inputs


def _run(rows: list[ManifestRow], out: Path, func: Callable[..., dict],
         identity: Callable[[ManifestRow], Any], executor: Executor, cfg: CohortConfig, *, base: Path,
         on_result: Callable[[dict], None] | None, store) -> CohortRun:
    (out / "patients").mkdir(parents=True, exist_ok=True)
    # stored: no path unless include_paths; shown on stderr: never a path (logs outlive the run)
    shown = {r.patient_id: _path_replacer(r, base) for r in rows}
    fixers = {r.patient_id: (lambda o: o) if cfg.include_paths else shown[r.patient_id] for r in rows}
    # a recorded rejection stands until the review changes (it is a decision, not a failure to retry)
    skip_status = {"ok", "rejected"} if cfg.retry_failed else {"ok", "error", "rejected"}
    token = uuid.uuid4().hex[:12]
    t0 = time.perf_counter()  # the client's hashing is part of the run's cost, so it is inside the timing
    plans = [_plan_row(r, out, identity, skip_status, fixers[r.patient_id], store) for r in rows]
    todo = [p for p in plans if p.action == "run"]
    refused = [p for p in plans if p.action == "refuse"]
    rejected = [p for p in plans if p.action == "reject"]
    n_run = len(todo) + len(refused)
    by_id = {p.row.patient_id: p for p in plans}
    reruns = {p.row.patient_id: p.reason for p in plans if p.action in ("run", "reject") and p.reason}
    from tqdm import tqdm

    bar = tqdm(total=n_run + len(rejected), file=sys.stderr, disable=not cfg.progress, unit="patient",
               desc="cohort")
    for pid, why in reruns.items():
        bar.write(f"{pid}: re-run: {shown[pid](why)}", file=sys.stderr)

    def done(res: dict) -> None:
        plan = by_id[res["patient_id"]]
        rec = res.get("record")
        ran, ran_inputs = _computed_case(plan, rec)
        if ran is not None:
            # An image was replaced while the patient ran: record the case that was computed.
            res.update(case_hash=ran, case_inputs=ran_inputs)
            bar.write(f"{res['patient_id']}: its inputs changed while it ran; the result is for the inputs "
                      "it read", file=sys.stderr)
        elif plan.case is not None:
            res.update(case_hash=plan.case.hash, case_inputs=plan.case.inputs)
        else:  # refused before its inputs could be read
            res.update(case_hash=None, case_inputs=None)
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

    engine = "in-process"  # what ran: a run with nothing to dispatch starts no cluster
    try:
        for p in refused:
            assert p.error is not None  # a refusal carries its error, a rejection its decision
            done(_error_result(p.row, p.error, run_token=token, elapsed_s=0.0, tb=None))
        for p in rejected:
            assert p.decision is not None
            done(_rejected_result(p.row, p.decision, run_token=token))
        # a corrected review's corrections travel with its row's function (the store stays in the client)
        tasks = [(p.row.patient_id, functools.partial(
            safe_call, functools.partial(func, corrections=p.corrections) if p.corrections else func, p.row, token))
            for p in todo]
        if tasks:
            engine = executor.label
        for res in executor.run(tasks):
            done(res.value if res.ok else _failed_task(by_id[res.key].row, res, run_token=token))
    finally:
        bar.close()
        elapsed = time.perf_counter() - t0
        df = load_results(out, rows)
        table_path = _write_table(df, out, cfg.fmt)
    n_ok = int((df["status"] == "ok").sum()) if len(df) else 0
    n_failed = int((df["status"] == "error").sum()) if len(df) else 0
    n_rejected = int((df["status"] == "rejected").sum()) if len(df) else 0
    n_skipped = len(rows) - n_run - len(rejected)
    return CohortRun(out, table_path, len(rows), n_ok, n_failed, n_skipped, n_run, elapsed, engine, df,
                     reruns, n_rejected)
