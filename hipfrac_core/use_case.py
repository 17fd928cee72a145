"""The one use case of hipfrac: a case in, its assessment, ensemble, report and visit out.

    CaseInputs --assess--> Assessment --(ensemble_n)--> ensemble --(db)--> pending visit --(out)--> report set
                                                                   visit published <--/  (withdrawn if it fails)

:func:`run_case` is what ``hipfrac assess`` (and ``demo``), the GUI's report
export and the cohort worker call; none of them composes these steps itself.
The order is fixed here once:

1. refuse what cannot be used before any computing: the output folder (a
   file, a foreign folder, or another case's report unless ``replace``),
   the store's patient key (a hip scan without a DICOM Patient ID and no key,
   or a store whose key file is missing when the key is to be derived) and a
   hip and a whole-body image given the wrong way round when their DICOM
   headers say so (:func:`refuse_swapped_images`) -- so an earlier complete
   report in ``out`` is never replaced by a failure report;
2. assess through the stage graph (a GUI session hands in its own graph, so
   nothing is computed twice);
3. the fall ensemble when the case's options ask for one -- a precomputed
   ensemble is used only if it carries this case's hash;
4. file the visit in the case store, once per case hash, *pending* its
   report (the trend of the report includes it; history does not yet);
5. publish the report set -- its hash is recorded on the pending visit just
   before -- then mark the visit published (one statement).  If publishing
   fails, a visit filed by step 4 is withdrawn; if the process dies, the
   visit stays pending, is no visit, and the next run of the same case
   completes it (:mod:`hipfrac_core.store.visits`).

Every result (:class:`CaseRun`) carries the case hash of the inputs it was
computed from.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping

from hipfrac_core.case import CaseInputs
from hipfrac_core.errors import InputError

if TYPE_CHECKING:
    from hipfrac_core.assessment import Assessment
    from hipfrac_core.report.trend import Trend
    from hipfrac_core.stages import StageGraph
    from hipfrac_core.two_levels import ForkedBody

__all__ = ["CaseRun", "run_case", "case_ensemble", "refuse_swapped_images"]


@dataclass(frozen=True)
class CaseRun:
    """What :func:`run_case` did for one case (frozen; falsy when the assessment is incomplete).

    Attributes
    ----------
    case_hash : str
        SHA-256 of the case's inputs; the assessment, the ensemble, the visit
        and the report files all belong to it.
    assessment : Assessment
    ensemble : dict or None
        The report's ``ensemble`` object (its own ``case_hash`` equals this one).
    files : dict of str to Path
        Published report files by format ("json", "pdf", "html"); empty without ``out``.
    out : Path or None
        The report folder.
    visit : dict or None
        ``patient_key``, ``assessment_id``, ``new`` (False: the case was filed
        already) and ``visits`` (how many the store holds for the patient).
    warnings : tuple of str
    timing_s : dict of str to float
        Seconds per step.
    """

    case_hash: str
    assessment: "Assessment"
    ensemble: Mapping[str, Any] | None = None
    files: Mapping[str, Path] = field(default_factory=dict)
    out: Path | None = None
    visit: Mapping[str, Any] | None = None
    warnings: tuple[str, ...] = ()
    timing_s: Mapping[str, float] = field(default_factory=dict)

    def __bool__(self) -> bool:
        return bool(self.assessment)

    def to_dict(self) -> dict[str, Any]:
        """The summary ``hipfrac assess --json`` prints (SI units; no identifiers, no paths but the files')."""
        a = self.assessment
        rec = a.record
        body = rec.get("body") or {}
        return {"ok": bool(a), "case_hash": self.case_hash, "failed_step": a.failed_step, "reason": a.reason,
                "route": body.get("route"), "files": {k: str(v) for k, v in self.files.items()},
                "fri": {case: a.fri(case) for case in rec.get("fe", {})},
                "body_level": rec.get("body_level"), "bmd": rec.get("bmd"),
                **({"ensemble": dict(self.ensemble)} if self.ensemble is not None else {}),
                **({"store": dict(self.visit)} if self.visit is not None else {}),
                "warnings": list(self.warnings), "timing_s": dict(self.timing_s)}


def case_ensemble(a: "Assessment", *, graph: "StageGraph | None" = None, sensitivity: bool = False
                  ) -> dict | None:
    """The ``ensemble`` object of a complete assessment whose options ask for one (None otherwise).

    Computed by :func:`hipfrac_core.ensemble.run_case_ensemble` with the
    case's N, seed, prior and FE options, memoised in ``graph`` on the case
    hash (and ``sensitivity``).
    """
    if a.options.ensemble_n is None or not a:
        return None
    from hipfrac_core.ensemble.case import run_case_ensemble  # scipy.stats, SALib: only when asked for

    if graph is None:
        return run_case_ensemble(a, sensitivity=sensitivity)
    return graph.memo("ensemble", {"case": a.case_hash, "sensitivity": bool(sensitivity)},
                      lambda: run_case_ensemble(a, sensitivity=sensitivity))


#: The scan type a file must not state for each role, and the role it would then belong to.
_OTHER_ROLE = {"hip": "whole_body", "whole_body": "hip"}
_ROLE_WORDS = {"hip": "hip", "whole_body": "whole-body"}


def refuse_swapped_images(case: CaseInputs, graph: "StageGraph") -> None:
    """Refuse a case whose hip image says it is a whole-body scan, or the reverse (DICOM Protocol Name/Body Part).

    The images are read through ``graph`` (memoised: the assessment reads
    them from there).  An image that cannot be read is left to the
    assessment, which records why; only a swap the files themselves state
    is refused here.

    Raises
    ------
    InputError
        Naming both roles and what the file says it is.
    """
    from hipfrac_core.errors import HipfracError

    for role, other in _OTHER_ROLE.items():
        try:
            img = graph.image(case, role)
        except HipfracError:
            continue
        if img is not None and img.provenance.details.get("file_scan_type") == other:
            raise InputError(f"the {_ROLE_WORDS[role]} image is, by its DICOM header, a {_ROLE_WORDS[other]} scan; "
                             "expected a hip scan as the hip image and a whole-body scan as the whole-body image "
                             "(were the two swapped?)")


def _patient_id_for_store(case: CaseInputs, patient_key: str | None, patient_id: str | None) -> str | None:
    """The DICOM Patient ID the store's key is derived from, or None when a key was given; refused when neither."""
    if patient_key is not None:
        return None
    if patient_id:
        return patient_id
    from hipfrac_core.store.visits import dicom_patient_id

    hip = case.patient.hip
    src = hip if isinstance(hip, (str, os.PathLike)) else None
    pid = dicom_patient_id(src) if src is not None else None
    if pid is None:
        raise InputError("filing a visit needs a patient key (--patient KEY): the hip image has no DICOM "
                         "Patient ID to derive a pseudonymous key from")
    return pid


def run_case(case: CaseInputs, *, out: str | os.PathLike | None = None, graph: "StageGraph | None" = None,
             ensemble: Mapping[str, Any] | None = None, sensitivity: bool = False,
             include_identifiers: bool = False, replace: bool = False, db: str | None = None,
             patient_key: str | None = None, patient_id: str | None = None,
             key_file: str | os.PathLike | None = None,
             before_publish: Callable[["Assessment"], None] | None = None, fork_body: bool = False) -> CaseRun:
    """Assess a case, run its ensemble, file its visit and publish its report (module doc for the order).

    Parameters
    ----------
    case : CaseInputs
    out : path, optional
        Report folder (created); None writes no report (a cohort keeps its own records).
    graph : StageGraph, optional
        The stage memo (the GUI's session graph); default a fresh one.
    ensemble : dict, optional
        A fall ensemble computed earlier (the GUI's background one); used only
        when its ``case_hash`` is this case's, else computed again.
    sensitivity : bool
        With the ensemble: Sobol' indices and the measurement uncertainty.
    include_identifiers : bool
        Put the DICOM identifiers into the report (off: de-identified).
    replace : bool
        Replace a report of another case in ``out`` (off: refused, naming both).
    db : str, optional
        Case store (SQLite path or database URL) to file the visit in.
    patient_key, patient_id : str, optional
        The store's pseudonymous key, or the Patient ID it is derived from
        (default: the hip scan's DICOM Patient ID).
    key_file : path, optional
        The store's key file (default: ``HIPFRAC_KEY_FILE``, else the key
        folder's; :mod:`hipfrac_core.store.keys`).
    before_publish : callable, optional
        Called with the assessment after computing and before anything is
        filed or written (a test's fault injection, a GUI's progress line).
    fork_body : bool
        Compute the body level in a forked child while this process prepares
        the femur level (:func:`hipfrac_core.assessment.assess`; the same
        results), and with ``out`` render the report there too
        (:class:`~hipfrac_core.two_levels.ForkedBody` with ``report=True``):
        for a command that runs one case per process.  The child is forked
        once the inputs are checked, the images read and the modules both
        processes need imported (a child forked before the femur level's
        imports made them twice: 0.36 s more CPU for no shorter path).

    Returns
    -------
    CaseRun

    Raises
    ------
    HipfracError
        Inputs, output folder or store key that cannot be used -- before any computing.
    """
    from hipfrac_core.stages import StageGraph

    if not isinstance(case, CaseInputs):
        raise TypeError(f"run_case needs CaseInputs, got {type(case).__name__}")
    folder = None
    if out is not None:
        from hipfrac_core.report import prepare_output_folder

        folder = prepare_output_folder(out, case_hash=case.hash, replace=replace)
    pid = _patient_id_for_store(case, patient_key, patient_id) if db is not None else None
    if db is not None:  # opened and checked before minutes of computing: a store that cannot be used is refused now
        from hipfrac_core.store import Store

        with Store(db, key_file=key_file) as store:
            if pid is not None:  # the key is derived after the computing: a missing one is refused now too
                store.require_key()
    graph = graph if graph is not None else StageGraph()
    refuse_swapped_images(case, graph)
    # imported before the fork: the child needs the femur level's modules too (to unpickle the assessment it renders)
    import hipfrac_core.assessment  # noqa: F401

    child = None
    if fork_body:
        from hipfrac_core.two_levels import ForkedBody, can_fork

        if can_fork():  # forked with the inputs checked, the images read and the modules both processes use loaded
            child = ForkedBody(graph, case, report=folder is not None)
    try:
        return _run(case, graph, child, folder=folder, ensemble=ensemble, sensitivity=sensitivity,
                    include_identifiers=include_identifiers, replace=replace, db=db, patient_key=patient_key,
                    pid=pid, key_file=key_file, before_publish=before_publish)
    finally:
        if child is not None:
            child.close()


def _run(case: CaseInputs, graph: "StageGraph", child: "ForkedBody | None", *, folder: Path | None,
         ensemble: Mapping[str, Any] | None, sensitivity: bool, include_identifiers: bool, replace: bool,
         db: str | None, patient_key: str | None, pid: str | None, key_file: str | os.PathLike | None,
         before_publish: Callable[["Assessment"], None] | None) -> CaseRun:
    """Steps 2-5 of :func:`run_case` (its inputs checked; ``child`` computing the body level, or None)."""
    from hipfrac_core.assessment import assess

    a = assess(case, graph=graph, body_child=child)
    timing = dict(a.timing_s)
    warnings = list(a.warnings)
    ens = None
    if case.options.ensemble_n is not None:
        if not a:
            warnings.append("fall ensemble not run: the assessment is incomplete")
        elif ensemble is not None and ensemble.get("case_hash") == a.case_hash and not sensitivity:
            ens = dict(ensemble)
        else:
            t0 = time.perf_counter()
            ens = case_ensemble(a, graph=graph, sensitivity=sensitivity)
            timing["ensemble"] = time.perf_counter() - t0
    if before_publish is not None:
        before_publish(a)
    visit: dict[str, Any] | None = None
    trend = None
    pending = folder is not None  # with a report to publish, the visit is filed pending it (module doc)
    if db is not None and a:
        visit, trend = _file(a, db=db, patient_key=patient_key, patient_id=pid, key_file=key_file, pending=pending)
        _visit_test_pause("filed")
    files: dict[str, Path] = {}
    if folder is not None:
        from hipfrac_core.report import write_report

        filed = visit  # bound for the callbacks below (mypy: not None there once checked)

        def rendered(sha256: str) -> None:  # the hash of the set about to be published, on its pending visit
            if filed is not None and filed["pending"]:
                aid = filed["assessment_id"]
                _on_store(db, key_file, lambda store, v: v.set_pending_report(store, aid, sha256))
            _visit_test_pause("rendered")

        try:
            files = dict(write_report(a, folder, include_identifiers=include_identifiers, ensemble=ens, trend=trend,
                                      replace=replace, on_rendered=rendered,
                                      render=child.render if child is not None else None))
        except BaseException:  # whatever stopped the publishing (re-raised): the visit goes with its report
            if filed is not None and filed["new"]:
                aid = filed["assessment_id"]
                _on_store(db, key_file, lambda store, v: v.withdraw_visit(store, aid))
            raise
        if filed is not None and filed["pending"]:
            aid = filed["assessment_id"]
            _visit_test_pause("published")
            _on_store(db, key_file, lambda store, v: v.mark_published(store, aid))
    if visit is not None:
        visit = {k: v for k, v in visit.items() if k != "pending"}
    # case.hash is a.case_hash: assess() records the case's own hash
    return CaseRun(case_hash=case.hash, assessment=a, ensemble=ens, files=files, out=folder, visit=visit,
                   warnings=tuple(dict.fromkeys(warnings)), timing_s=timing)


def _visit_test_pause(point: str) -> None:
    """Stop at ``point`` of filing a visit when ``HIPFRAC_TEST_VISIT_PAUSE`` names it (unset: never).

    The SIGKILL test (tests/store/test_visit_atomic.py) kills ``hipfrac
    assess --db`` there: the child says where it stopped on stderr and
    waits to be killed.
    """
    if os.environ.get("HIPFRAC_TEST_VISIT_PAUSE") == point:
        import sys

        print(f"hipfrac-test-paused {point}", file=sys.stderr, flush=True)
        time.sleep(600)


def _on_store(db, key_file, fn: Callable[[Any, Any], None]) -> None:
    """``fn(store, visits module)`` on the store at ``db`` (opened for it, closed after)."""
    from hipfrac_core.store import Store, visits

    with Store(db, key_file=key_file) as store:
        fn(store, visits)


def _file(a: "Assessment", *, db: str, patient_key: str | None, patient_id: str | None,
          key_file: str | os.PathLike | None, pending: bool) -> tuple[dict[str, Any], "Trend"]:
    """File the visit once per case hash (``pending`` its report); the visit and the trend (this visit marked)."""
    from hipfrac_core.report import Trend
    from hipfrac_core.store import Store
    from hipfrac_core.store.visits import file_visit, visit_rows

    with Store(db, key_file=key_file) as store:
        v = file_visit(store, a, patient_key=patient_key, patient_id=patient_id, pending=pending)
        rows = visit_rows(store, v.patient_key, current=v.assessment_id)
    trend = Trend.from_history(rows, current_case_hash=a.case_hash)
    return {**v.to_dict(), "visits": len(trend.visits), "pending": v.pending}, trend
