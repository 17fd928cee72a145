"""The stage graph of a case: every stage memoised on the hash of exactly its own inputs.

    images --> whole-body estimate --> body (fall, impact) --> load cases --+
    hip image + hip corrections ----> segmentation --------------------------+--> FE per load case --> femur
                                                                                        \\--> ensemble

:class:`StageGraph` is the one cache of stage results in hipfrac.  The GUI
keeps one per session, ``hipfrac assess`` and the cohort worker use a fresh
one per case; :func:`hipfrac_core.assessment.assess` computes through it.
Each stage's key is the SHA-256 of that stage's inputs only, so changing the
head circle re-runs segmentation and FE and reuses the body level, and
changing an initial fall angle re-runs the body level and FE and reuses the
segmentation.

Rules that keep one case's results from reaching another:

* a key names content, never a position: images by the SHA-256 of their file
  (or of their pixels, spacing and side for an in-memory image), numbers by
  value, options by their JSON form;
* failures are never cached: an exception propagates and a falsy result (a
  failed segmentation, a fall that never reached the ground) is returned but
  not kept, so the next call tries again;
* results are frozen dataclasses (the segmentation's arrays are shared
  read-only by :func:`~hipfrac_core.femur.segmentation.segment_femur`'s own
  prefix cache, which is keyed by the pixels' SHA-256 too).

>>> g = StageGraph(max_entries=2)
>>> g.memo("demo", {"x": 1}, lambda: 41) + 1
42
>>> g.memo("demo", {"x": 1}, lambda: 0)  # the same inputs: the kept value
41
>>> g.stats()["hits"], g.stats()["entries"]
(1, 1)
"""
from __future__ import annotations

import dataclasses
import threading
from collections import OrderedDict
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, TypeVar

from hipfrac_core.case import CaseInputs, case_hash
from hipfrac_core.imaging.image import DXAImage

if TYPE_CHECKING:
    from hipfrac_core.body.from_dxa import WholeBodyEstimate
    from hipfrac_core.femur.analysis import FEResult
    from hipfrac_core.femur.geometry import FemurGeometry
    from hipfrac_core.pipeline import BodyStage, FemurStage, LoadCase

__all__ = ["StageGraph", "FEMUR_CORRECTIONS"]

T = TypeVar("T")

#: Corrections that belong to the hip image (the femur level); the rest belong to the whole body.
FEMUR_CORRECTIONS = ("head_circle", "neck_region", "contour")


def _kept(value: Any) -> bool:
    """Whether a result may be cached: anything but a falsy stage result (a failure)."""
    try:
        return bool(value) or value is None
    except (TypeError, ValueError):  # numpy arrays and the like: not a failure
        return True


class StageGraph:
    """A bounded, thread-safe memo of stage results keyed by the hash of each stage's inputs.

    Parameters
    ----------
    max_entries : int
        How many results to keep (least recently used go first); 0 keeps none.
    """

    def __init__(self, max_entries: int = 64) -> None:
        self.max_entries = int(max_entries)
        self._memo: OrderedDict[tuple[str, str], Any] = OrderedDict()
        self._lock = threading.RLock()
        self._hits = 0
        self._misses = 0
        self._computed: list[str] = []

    # ------------------------------------------------------------------ memo
    @staticmethod
    def memo_key(stage: str, key: Any) -> tuple[str, str]:
        """The memo's key of ``stage`` with inputs ``key``: the stage and the SHA-256 of both."""
        return (stage, case_hash({"stage": stage, "inputs": key}))

    def _take(self, k: tuple[str, str]) -> tuple[bool, Any]:
        """(True, the kept result) of memo key ``k``, counted as a hit, else (False, None); the lock held."""
        if k in self._memo:
            self._memo.move_to_end(k)
            self._hits += 1
            return True, self._memo[k]
        return False, None

    def memo(self, stage: str, key: Any, compute: Callable[[], T]) -> T:
        """``compute()`` unless a kept result of ``stage`` has the same inputs ``key`` (plain JSON)."""
        k = self.memo_key(stage, key)
        with self._lock:
            found, kept = self._take(k)
            if found:
                return kept
            self._misses += 1
        value = compute()  # outside the lock: a long FE solve must not block a reader of another stage
        with self._lock:
            self._computed.append(stage)
            if self.max_entries > 0 and _kept(value):
                self._memo[k] = value
                self._memo.move_to_end(k)
                while len(self._memo) > self.max_entries:
                    self._memo.popitem(last=False)
        return value

    def stats(self) -> dict[str, int]:
        """``hits``, ``misses`` and ``entries`` (for tests and benchmarks)."""
        with self._lock:
            return {"hits": self._hits, "misses": self._misses, "entries": len(self._memo)}

    def computed(self) -> list[str]:
        """The stages computed (not taken from the memo) since the last call, in order; then forgets them."""
        with self._lock:
            out, self._computed = self._computed, []
        return out

    def entries(self, stages: tuple[str, ...]) -> list[tuple[tuple[str, str], Any]]:
        """The kept results of ``stages`` as (memo key, value), oldest first (a child process's, for :meth:`adopt`)."""
        with self._lock:
            return [(k, v) for k, v in self._memo.items() if k[0] in stages]

    def adopt(self, entries: list[tuple[tuple[str, str], Any]]) -> None:
        """Keep results computed by another process's graph of the same case (its :meth:`entries`), as computed here."""
        with self._lock:
            for k, v in entries:
                if k not in self._memo:
                    self._computed.append(k[0])
                    self._misses += 1
                if self.max_entries > 0:
                    self._memo[k] = v
                    self._memo.move_to_end(k)
                    while len(self._memo) > self.max_entries:
                        self._memo.popitem(last=False)

    def clear(self) -> None:
        with self._lock:
            self._memo.clear()

    # ------------------------------------------------------------ keys
    @staticmethod
    def _image_key(case: CaseInputs, role: str) -> dict:
        o = case.options
        spacing = o.hip_spacing_mm if role == "hip" else o.whole_body_spacing_mm
        return {"image": case.inputs["images"].get(role), "spacing_mm": spacing,
                "side": o.side if role == "hip" else None, "identifiers": bool(o.include_identifiers)}

    def _wb_key(self, case: CaseInputs) -> dict:
        p = case.inputs["patient"]
        return {"whole_body": self._image_key(case, "whole_body"), "sex": p["sex"], "height_m": p["height_m"],
                "mass_kg": p["mass_kg"], "landmarks": _jsonable(case.correction("whole_body_landmarks"))}

    def _body_key(self, case: CaseInputs) -> dict:
        return {**self._wb_key(case), "stt_m": case.inputs["patient"]["stt_m"],
                "body_level": case.inputs["options"]["body_level"]}

    def _segmentation_key(self, case: CaseInputs, corrected: bool) -> dict:
        corr = {k: _jsonable(v) for k, v in case.corrections_by_kind().items() if k in FEMUR_CORRECTIONS}
        return {"hip": self._image_key(case, "hip"), "side": case.options.side,
                "corrections": corr if corrected else {}}

    # ------------------------------------------------------------ stages
    def image(self, case: CaseInputs, role: str) -> DXAImage | None:
        """The case's ``role`` image ("hip" or "whole_body") as a DXAImage (read once per content)."""
        src = case.patient.hip if role == "hip" else case.patient.whole_body
        if src is None or isinstance(src, DXAImage):
            return src
        from hipfrac_core.imaging.loader import load_image

        o = case.options
        spacing = o.hip_spacing_mm if role == "hip" else o.whole_body_spacing_mm
        return self.memo("image", self._image_key(case, role), lambda: load_image(
            Path(src), spacing_mm=spacing, scan_type=role, side=o.side if role == "hip" else None,
            include_identifiers=o.include_identifiers))

    def _hip_image(self, case: CaseInputs) -> DXAImage:
        hip = self.image(case, "hip")
        if hip is None:
            raise ValueError("the case has no hip image")
        return hip

    def whole_body_estimate(self, case: CaseInputs) -> "WholeBodyEstimate | None":
        """Segments from the whole-body image (Section 4.1); None without one; falsy with a reason on failure."""
        wb = self.image(case, "whole_body")
        if wb is None:
            return None
        from hipfrac_core.pipeline import body_estimate

        p = case.patient
        lm = case.correction("whole_body_landmarks")
        return self.memo("whole_body", self._wb_key(case), lambda: body_estimate(
            wb, sex=p.sex, height_m=p.height_m, mass_kg=p.mass_kg, landmarks=lm))

    def body(self, case: CaseInputs) -> "BodyStage":
        """The body level (fall, impact, joint force; Chapter 4) after the one body-setup rule."""
        from hipfrac_core.body.route import body_setup
        from hipfrac_core.pipeline import body_stage

        est = self.whole_body_estimate(case)
        p = case.patient

        def compute() -> "BodyStage":
            setup = body_setup(sex=p.sex, height_m=p.height_m, mass_kg=p.mass_kg, stt_m=p.stt_m,
                               whole_body_estimate=est)
            stage = body_stage(setup, case.options.body_level)
            return dataclasses.replace(stage, inputs_hash=case_hash(self._body_key(case)))

        return self.memo("body", self._body_key(case), compute)

    def segmentation(self, case: CaseInputs, *, corrected: bool = True) -> "FemurGeometry":
        """The contour of the proximal femur (Section 5.1), with the case's corrections unless ``corrected=False``."""
        from hipfrac_core.pipeline import segment_stage

        hip = self._hip_image(case)
        corr = {k: v for k, v in case.corrections_by_kind().items() if k in FEMUR_CORRECTIONS} if corrected else {}
        return self.memo("segmentation", self._segmentation_key(case, corrected), lambda: segment_stage(
            hip, side=case.options.side, corrections=corr))

    def fe(self, case: CaseInputs, load: "LoadCase", *, mesh: Any = None, workspace: Any = None) -> "FEResult":
        """The FE result of one load case on the case's corrected segmentation (Sections 5.2-5.5).

        ``mesh`` and ``workspace`` (:class:`~hipfrac_core.femur.analysis.FEWorkspace`)
        share the work of the case's other load cases; they do not change the result.
        """
        from hipfrac_core.pipeline import fe_stage

        hip = self._hip_image(case)
        geom = self.segmentation(case)
        key = {"segmentation": self._segmentation_key(case, True), "load": {"name": load.name, **load.to_dict()},
               "fe": case.options.fe.flat(), "neck_abmd_g_cm2": case.patient.neck_abmd_g_cm2}
        return self.memo("fe", key, lambda: fe_stage(hip, geom, load, fe=case.options.fe,
                                                    neck_abmd_g_cm2=case.patient.neck_abmd_g_cm2, mesh=mesh,
                                                    progress=False, workspace=workspace))

    def femur(self, case: CaseInputs, body: "BodyStage", *, tick: Callable[[str], None] | None = None,
              workspace: Any = None) -> "FemurStage":
        """Segmentation, FE of every load case of ``body`` and the neck aBMD/T-score (:func:`~hipfrac_core.pipeline.femur_stage`).

        ``workspace``: the cases' :class:`~hipfrac_core.femur.analysis.FEWorkspace`
        (one prepared beforehand; default a fresh one).
        """
        from hipfrac_core.pipeline import femur_stage

        hip = self._hip_image(case)
        o = case.options

        def segment(_hip: DXAImage, **_: Any) -> "FemurGeometry":
            return self.segmentation(case)

        def solve(_hip: DXAImage, _geom: Any, load: "LoadCase", **kw: Any) -> "FEResult":
            return self.fe(case, load, mesh=kw.get("mesh"), workspace=kw.get("workspace"))

        kw: dict[str, Any] = {} if tick is None else {"tick": tick}
        if workspace is not None:
            kw["workspace"] = workspace
        return femur_stage(hip, body, corrections={}, side=o.side, fe=o.fe, nonsubject_specific=o.nonsubject_specific,
                           neck_abmd_g_cm2=case.patient.neck_abmd_g_cm2, tscore_reference=o.tscore_reference,
                           segment=segment, solve=solve, **kw)


def _jsonable(v: Any) -> Any:
    from hipfrac_core.io_utils import to_jsonable

    return to_jsonable(v)
