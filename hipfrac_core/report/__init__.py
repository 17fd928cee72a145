"""Reports of one assessment: report.json (schema-validated), report.pdf, report.html.

:func:`write_report` renders everything in memory first and only then
publishes the files as one set (:mod:`hipfrac_core.report.publish`): a
reader of the output folder sees the complete earlier set or the complete
new one, never a mix and never a temporary file, whatever moment the process
is killed at.  The output folder is owned by the report: it must be absent,
empty, or hold only an earlier report set (:func:`prepare_output_folder`,
which front ends call before any computing).  The files carry the case hash
and report.json the SHA-256 of its siblings, so :func:`read_report_set` can
tell a mixed or incomplete set (:mod:`hipfrac_core.report.report_set`).
Reports are de-identified unless ``include_identifiers`` (no patient ID,
DICOM name/ID/birth date or image paths).

Fall conditions (issue 19): every report lists the conditions the fall was
simulated with (a "Fall conditions" section in the PDF and HTML,
``fall_conditions`` in report.json) and calls the fall "standard" only when
they are the thesis's defaults (:mod:`hipfrac_core.report.fall_conditions`).

Patient history (issue 14): ``trend=`` (a :class:`~hipfrac_core.report.trend.Trend`
of the patient's visits, this one included, built by the caller from the
case store) adds a "Trend over visits" section -- a plot and a table of
neck aBMD and neck FRI by visit date -- to the PDF and HTML, and ``trend``
to report.json, when it has more than one visit.  Its visit dates are the
only dates of the patient a report shows, because the clinician asked for
the history (:mod:`hipfrac_core.report.trend`).
"""
from __future__ import annotations

import datetime as _dt
import json
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Callable

from hipfrac_core.errors import InputError, OutputError
from hipfrac_core.io_utils import safe_join, to_jsonable
from hipfrac_core.report.fall_conditions import fall_conditions_record
from hipfrac_core.report.publish import check_target, publish_folder
from hipfrac_core.report.report_set import case_hash_of, is_report_file, read_report_set, sibling_digests
from hipfrac_core.report.trend import Trend

__all__ = ["write_report", "render_report", "report_set_sha256", "build_report_dict", "validate_report", "load_schema", "prepare_output_folder",
           "read_report_set", "default_report_folder", "REPORT_FILES", "REPORTS_ROOT_NAME", "Trend"]

REPORT_FILES = {"json": "report.json", "pdf": "report.pdf", "html": "report.html"}
#: The folder (in the user's home) under which :func:`default_report_folder` puts one folder per case.
REPORTS_ROOT_NAME = "hipfrac-reports"


def default_report_folder(case_hash: str, *, root: str | Path | None = None,
                          date: _dt.date | None = None) -> Path:
    """The default folder of a case's report: ``~/hipfrac-reports/<YYYY-MM-DD>-<first 12 hex of the case hash>``.

    One folder per case, so the reports of two patients (or of one patient's
    corrected case) never replace each other.

    >>> default_report_folder("0123456789abcdef" * 4, root="/r", date=_dt.date(2026, 12, 20)).as_posix()
    '/r/2026-12-20-0123456789ab'
    """
    if not case_hash:
        raise InputError("a report folder is named by the case hash; expected the case hash of an assessment")
    base = Path(root) if root is not None else Path.home() / REPORTS_ROOT_NAME
    day = date if date is not None else _dt.date.today()
    return base / f"{day.isoformat()}-{case_hash[:12]}"


def _expected() -> str:
    return "one holding only an earlier hipfrac report (" + ", ".join(REPORT_FILES.values()) + ")"


@lru_cache(maxsize=1)
def load_schema() -> dict:
    """The JSON Schema of report.json (package data ``report/schema.json``)."""
    return json.loads(resources.files("hipfrac_core.report").joinpath("schema.json").read_text())


#: jsonschema's optional format-checker libraries (jsonschema/_format.py): none is used here.
_FORMAT_PLUGINS = ("rfc3987_syntax", "rfc3987", "fqdn", "rfc3986_validator", "rfc3339_validator", "webcolors",
                   "jsonpointer", "uri_template", "isoduration")


def _jsonschema():
    """The jsonschema package, imported without its optional format-checker plugins.

    jsonschema registers a format checker for every format library it finds;
    ``rfc3987_syntax`` builds a Lark grammar when imported, which took longer
    than the whole report (about 1 s on 2 cores; 25 times numpy's import),
    and the others (isoduration with arrow and dateutil, fqdn, webcolors,
    ...) cost another 0.06 s of CPU, a third of jsonschema's import.  The
    report's schema is validated without format checking (formats are
    annotations in Draft 2020-12), so those checkers are never used here.
    When jsonschema is already loaded, nothing changes; a plugin already
    loaded is left alone; afterwards the plugins can still be imported by
    whoever needs them (only jsonschema's checks of their formats stay
    unregistered in this process).
    """
    import sys

    if "jsonschema" not in sys.modules:
        blocked = [m for m in _FORMAT_PLUGINS if m not in sys.modules]
        for m in blocked:
            sys.modules[m] = None  # type: ignore[assignment]  # import of it raises ImportError
        try:
            import jsonschema
        finally:
            for m in blocked:
                if m in sys.modules and sys.modules[m] is None:
                    del sys.modules[m]
    import jsonschema

    return jsonschema


def validate_report(rep: dict) -> None:
    """Raise ``jsonschema.ValidationError`` when ``rep`` does not follow the schema (no format checking)."""
    _jsonschema().Draft202012Validator(load_schema()).validate(rep)


def build_report_dict(assessment, *, include_identifiers: bool = False, files=(), ensemble=None,
                      trend: Trend | None = None, validate: bool = True) -> dict:
    """The report JSON: the assessment record (de-identified unless asked) plus report metadata.

    ``fall_conditions``: the conditions the fall was simulated with, from the
    assessment's body-level options, as ``{"standard": bool, "rows": [[label,
    words], ...]}`` (:func:`hipfrac_core.report.fall_conditions.fall_conditions`);
    ``standard`` is True only for the thesis's defaults (Section 4.2), and
    every text of the report about the single fall follows it.

    ``ensemble``: the fall-ensemble object of this case (``EnsembleResult.to_dict()``
    plus ``case_hash``, e.g. :func:`hipfrac_core.ensemble.run_case_ensemble`),
    stored as ``ensemble`` with its caveat in ``report.ensemble_meaning``.  One
    of another case (a different ``case_hash``) raises ``ValueError``.

    ``trend``: the patient's visits (:class:`Trend`, this one included);
    stored as ``trend`` (visit dates ``YYYY-MM-DD``, neck aBMD g/cm^2,
    T-score SD, neck FRI, impact force N) only when it has more than one
    visit.  A trend that does not mark this assessment's visit raises
    ``ValueError`` (it would be another patient's or another case's).

    ``validate=False`` leaves the schema check to the caller
    (:func:`render_report` checks the finished report.json once).
    """
    from hipfrac_core.report import content as C

    rep = assessment.to_dict(include_identifiers=include_identifiers, include_paths=False)
    # the fall the results are for, and whether it is the thesis's standard one (fall_conditions.py)
    rep["fall_conditions"] = fall_conditions_record(getattr(getattr(assessment, "options", None), "body_level", None))
    rep["report"] = {"include_identifiers": bool(include_identifiers), "fri_meaning": C.FRI_MEANING,
                     "treatment_threshold": C.TREATMENT_THRESHOLD, "limitations": list(C.LIMITATIONS),
                     "files": list(files)}
    if ensemble is not None:
        got = ensemble.get("case_hash")
        if got is not None and got != assessment.case_hash:
            raise ValueError(f"the fall ensemble belongs to case {got}, not to this assessment's "
                             f"{assessment.case_hash}")
        rep["ensemble"] = to_jsonable(dict(ensemble))
        rep["report"]["ensemble_meaning"] = C.ENSEMBLE_CAVEAT
    if trend is not None and trend.shown:
        if not any(v.current for v in trend.visits):
            raise ValueError("the trend does not include this assessment's visit (no visit is marked current)")
        rep["trend"] = to_jsonable(trend.to_dict())
    if validate:
        validate_report(rep)
    return rep


def prepare_output_folder(out_dir, *, case_hash: str | None = None, replace: bool = False) -> Path:
    """Check, before any computing starts, that a report set can be published into ``out_dir``.

    ``out_dir`` must be absent (its parent writable, or creatable), an empty
    folder, or a folder holding only an earlier hipfrac report set; not a
    file, a loop of symbolic links, a path through a file or a mount point.
    With ``case_hash``, an earlier report set of *another* case is refused
    too (naming both cases) unless ``replace``: one case's report never
    silently replaces another's.  :func:`write_report` checks the same again
    when it publishes.

    Returns
    -------
    Path
        The output folder, symbolic links resolved.

    Raises
    ------
    OutputError
        One line saying what is wrong with the folder.
    """
    path = check_target(out_dir, recognise=is_report_file, expected=_expected()).path
    if case_hash and not replace:
        try:
            data = (path / REPORT_FILES["json"]).read_bytes() if (path / REPORT_FILES["json"]).is_file() else None
        except OSError:
            data = None
        other = case_hash_of("json", data) if data is not None else None
        if other and other != case_hash:
            raise OutputError(f"{str(out_dir)!r} holds the report of another case ({other[:12]}...); this case is "
                              f"{case_hash[:12]}...: choose another folder, or choose to replace that report")
    return path


def report_set_sha256(files: dict[str, bytes]) -> str:
    """SHA-256 over a report set's files (names sorted; each name, its length and its bytes).

    >>> report_set_sha256({"report.json": b"{}"}) == report_set_sha256({"report.json": b"{}"})
    True
    """
    import hashlib

    h = hashlib.sha256()
    for name in sorted(files):
        data = files[name]
        h.update(name.encode("utf-8") + b"\0" + str(len(data)).encode("ascii") + b"\0" + data)
    return h.hexdigest()


def render_report(assessment, *, include_identifiers: bool = False, formats=("json", "pdf", "html"),
                  ensemble=None, trend: Trend | None = None, figures=None) -> dict[str, bytes]:
    """The bytes of each report file of ``assessment`` by format, rendered in memory (nothing is written).

    What :func:`write_report` publishes; arguments as its.  The same
    assessment gives the same bytes in any process (the PDF is dated by the
    record), so the rendering can run in a forked child that has the report
    modules loaded (:class:`hipfrac_core.two_levels.ForkedBody`).
    ``figures``: some figures drawn already, by name
    (:func:`hipfrac_core.report.figures.live_figures`), used as they are.

    Returns
    -------
    dict
        format ("json", "pdf", "html") -> the file's bytes.
    """
    from hipfrac_core.report.figures import all_figures
    from hipfrac_core.report.html import build_html
    from hipfrac_core.report.pdf import build_pdf

    # validated once, finished (the JSON adds only its siblings' digests): 0.02 s of a 0.17 s rendering
    rep = build_report_dict(assessment, include_identifiers=include_identifiers,
                            files=[REPORT_FILES[f] for f in formats], ensemble=ensemble, trend=trend, validate=False)
    rep = to_jsonable(rep)
    if "json" not in formats:
        validate_report(rep)
    figs = all_figures(assessment, rep, drawn=figures) if {"pdf", "html"} & set(formats) else {}
    payload = {}
    if "pdf" in formats:
        payload["pdf"] = build_pdf(rep, figs)
    if "html" in formats:
        payload["html"] = build_html(rep, figs)
    if "json" in formats:
        # report.json names its siblings' digests: a PDF/HTML of another run never passes for this set's
        rep["report"]["sha256"] = sibling_digests(payload)
        validate_report(rep)
        payload["json"] = (json.dumps(rep, indent=2) + "\n").encode("utf-8")
    return payload


#: ``render=`` of :func:`write_report`: renders elsewhere with :func:`render_report`'s arguments (None: not done).
Renderer = Callable[..., "dict[str, bytes] | None"]


def write_report(assessment, out_dir, *, include_identifiers: bool = False,
                 formats=("json", "pdf", "html"), ensemble=None, trend: Trend | None = None,
                 replace: bool = False, on_rendered=None, render: Renderer | None = None) -> dict[str, Path]:
    """Publish report.json / report.pdf / report.html for ``assessment`` as the contents of ``out_dir``.

    Everything is rendered in memory first (:func:`render_report`); then the
    files replace the folder's earlier report set all together or not at all
    (see :mod:`hipfrac_core.report.publish`).  Units are in every label of the PDF/HTML.
    ``ensemble`` (see :func:`build_report_dict`) adds the fall-ensemble
    section to the PDF and HTML and ``ensemble`` to report.json; ``trend``
    (see :func:`build_report_dict`) the "Trend over visits" section and
    ``trend``, when it has more than one visit.  A folder holding another
    case's report is refused unless ``replace`` (:func:`prepare_output_folder`).
    ``on_rendered(sha256)``, when given, is called with the report set's hash
    (:func:`report_set_sha256`) after rendering and before anything is
    written (the case store files its pending visit with it).
    With ``include_identifiers`` every file is written mode 0600 (owner only).
    ``render``, when given, is called with the assessment and
    :func:`render_report`'s keyword arguments and returns the same bytes
    rendered elsewhere (``hipfrac assess``: a forked child that loaded the
    report modules while this process computed the femur level), or None:
    then they are rendered here.

    Returns
    -------
    dict
        format -> path of the published file.

    Raises
    ------
    OutputError
        ``out_dir`` cannot take the report (see :func:`prepare_output_folder`);
        nothing is written then.
    """
    unknown = set(formats) - set(REPORT_FILES)
    if unknown:
        raise InputError(f"unknown report format(s) {sorted(unknown)}; expected some of {sorted(REPORT_FILES)}")
    out = Path(out_dir)
    for f in formats:
        safe_join(out, REPORT_FILES[f])  # a name that would leave the folder is refused before any work
    # refuse a folder that cannot take the set before the (slow) rendering
    prepare_output_folder(out, case_hash=getattr(assessment, "case_hash", None), replace=replace)
    kw = {"include_identifiers": include_identifiers, "formats": tuple(formats), "ensemble": ensemble, "trend": trend}
    payload = render(assessment, **kw) if render is not None else None
    if payload is None or set(payload) != set(formats):  # not rendered elsewhere: here (an error is raised here)
        payload = render_report(assessment, **kw)
    if on_rendered is not None:
        on_rendered(report_set_sha256({REPORT_FILES[f]: payload[f] for f in formats}))
    published = publish_folder(out, {REPORT_FILES[f]: payload[f] for f in formats}, recognise=is_report_file,
                               owned_names=REPORT_FILES.values(), expected=_expected(),
                               private=bool(include_identifiers))  # a report with identifiers: owner only (0600)
    return {f: published[REPORT_FILES[f]] for f in formats}
