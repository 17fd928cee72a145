"""The report of a case: where it goes, what it holds, and what was written -- each for one case hash.

:class:`ReportInputs` is a :class:`param.Parameterized` model (no panel).
Exports go through the core's one use case, :func:`hipfrac_core.use_case.run_case`,
with the session's stage graph (nothing is computed twice) and the
ensemble the session computed when its case hash matches.  The default
folder is the case's own, :func:`hipfrac_core.report.default_report_folder`
(``HIPAPP_OUTPUT`` replaces its ``~/hipfrac-reports`` root); a folder holding
another case's report is refused with the core's message naming both cases,
unless ``replace_report`` is ticked for that one write.  What was written is
a :class:`WrittenReport` that carries its case hash: the state drops it when
the case changes, and a view shows it only for its own case.
"""
from __future__ import annotations

import dataclasses
import os
import tempfile
from pathlib import Path
from typing import Any, Mapping

import param

from hipfrac_core.errors import InputError
from hipfrac_core.report import default_report_folder
from hipfrac_core.use_case import CaseRun, run_case

__all__ = ["ReportInputs", "WrittenReport", "report_root"]


def report_root() -> Path | None:
    """The root of the default report folders: ``HIPAPP_OUTPUT`` when set, else the core's (None)."""
    root = os.environ.get("HIPAPP_OUTPUT")
    return Path(root).expanduser() if root else None


@dataclasses.dataclass(frozen=True)
class WrittenReport:
    """A report set written for the case ``case_hash``: its files and the store's visit (or None)."""

    case_hash: str
    files: Mapping[str, Path]
    visit: Mapping[str, Any] | None = None


class ReportInputs(param.Parameterized):
    """The Report step's choices; ``case()``, ``graph`` and ``ensemble_status`` come from the session."""

    output_folder = param.String(default="", doc="Folder the report is written to (empty: the case's own folder).")
    replace_report = param.Boolean(default=False, doc="Replace another case's report in that folder (this write only).")
    include_ensemble = param.Boolean(default=True, doc="Put the fall ensemble (many simulated falls) in the report.")
    ensemble_n = param.Integer(default=1000, bounds=(8, 65536), doc="Simulated falls of the fall ensemble.")
    ensemble_seed = param.Integer(default=0, bounds=(0, None), doc="Seed of the fall ensemble (same seed, same falls).")
    written = param.Parameter(default=None, doc="The WrittenReport of the current case, or None (read-only for views).")

    def default_folder(self) -> Path | None:
        """The current case's own report folder (None without a case)."""
        try:
            case = self.case()
        except InputError:
            return None
        return None if case is None else default_report_folder(case.hash, root=report_root())

    def report_folder(self) -> Path | None:
        """The folder a write goes to: the one typed, else the case's own."""
        return Path(self.output_folder).expanduser() if self.output_folder else self.default_folder()

    def _computed_ensemble(self, case) -> dict | None:
        """The background ensemble's object when it is this case's full ensemble (run_case checks the hash again)."""
        st = self.ensemble_status
        if st.phase == "done" and st.case_hash == case.hash and st.record is not None:
            return st.record
        return None

    def _run(self, folder: Path, **filing) -> CaseRun:
        if self.include_identifiers:
            self._reread_with_identifiers()
        case = self.case()
        if case is None:
            raise InputError("load a patient first (step 1)")
        return run_case(case, out=folder, graph=self.graph, ensemble=self._computed_ensemble(case),
                        include_identifiers=self.include_identifiers, replace=bool(self.replace_report), **filing)

    def run_export(self, out_dir: str | os.PathLike | None = None, **filing) -> CaseRun:
        """Write report.json/.pdf/.html of the current case into ``out_dir`` (default :meth:`report_folder`).

        ``filing`` (``db``, ``patient_key``, ``patient_id``) files the visit in
        the case store, once per case hash (:func:`~hipfrac_core.use_case.run_case`).
        Sets :attr:`written` and un-ticks ``replace_report``.

        Raises
        ------
        HipfracError
            No case, a folder that is a file, or one holding another case's
            report (unless ``replace_report``) -- before anything is computed.
        """
        if out_dir is not None and not str(out_dir).strip():
            raise InputError("choose an output folder first")
        folder = Path(out_dir).expanduser() if out_dir is not None else self.report_folder()
        if folder is None:
            raise InputError("load a patient first (step 1)")
        if folder.exists() and not folder.is_dir():
            raise InputError(f"{str(folder)!r} is a file, expected a folder")
        run = self._run(folder, **filing)
        self.param.update(written=WrittenReport(run.case_hash, dict(run.files), run.visit), replace_report=False)
        return run

    def export_report(self, out_dir: str | os.PathLike | None = None, **filing) -> dict[str, Path]:
        """:meth:`run_export`'s files by format ("json", "pdf", "html")."""
        return {k: Path(v) for k, v in self.run_export(out_dir, **filing).files.items()}

    def report_bytes(self, **filing) -> dict[str, bytes]:
        """The report files as bytes keyed by suffix ("pdf", "json", "html"), via a temporary folder."""
        return self.report_run_bytes(**filing)[0]

    def report_run_bytes(self, **filing) -> tuple[dict[str, bytes], CaseRun]:
        """:meth:`report_bytes` and the :class:`~hipfrac_core.use_case.CaseRun` (its visit)."""
        with tempfile.TemporaryDirectory(prefix="hipapp-report-") as tmp:
            run = self._run(Path(tmp) / "report", **filing)
            return {Path(p).suffix.lstrip("."): Path(p).read_bytes() for p in run.files.values()}, run
