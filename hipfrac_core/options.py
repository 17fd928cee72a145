"""The options of a case: :class:`FEOptions` (the femur level's knobs) inside :class:`AssessOptions`.

Each knob has one spelling from the command line to the solver: ``--element``
is ``FEOptions.element`` is ``run_femur_fe(element=)``; ``--load-model`` is
``FEOptions.load_model`` is ``run_femur_fe(load_model=)``; ``--max-area`` is
``FEOptions.max_area_mm2``.  The fall ensemble takes the case's
:class:`FEOptions` (its unit loads use the same element, mesh and load model
as the single fall it is centred on).

In the JSON record and in the case hash the FE options keep their flat
``fe_*`` keys (``fe_element``, ``fe_load_model``, ``fe_max_area_mm2``,
``yield_law``): stored results are named by hashes of that form, and a new
object in the code must not re-run every stored case (:meth:`FEOptions.flat`).

>>> FEOptions(element="p2").flat()
{'fe_element': 'p2', 'fe_load_model': 'uniform', 'fe_max_area_mm2': None, 'yield_law': None}
>>> AssessOptions(fe=FEOptions(load_model="normal")).fe.load_model
'normal'
"""
from __future__ import annotations

import dataclasses
import numbers
from dataclasses import dataclass, field
from typing import Any, Mapping

from hipfrac_core.body.level import BodyLevelOptions
from hipfrac_core.errors import InputError

__all__ = ["FEOptions", "AssessOptions", "ELEMENTS", "LOAD_MODELS"]

#: FE elements: 3-node (the thesis) or 6-node triangles.
ELEMENTS = ("p1", "p2")
#: FE load models (Section 5.4; :mod:`hipfrac_core.femur.loads`).
LOAD_MODELS = ("uniform", "normal")

#: FEOptions field -> its key in the JSON record and the case hash.
_FLAT_KEYS = {"element": "fe_element", "load_model": "fe_load_model", "max_area_mm2": "fe_max_area_mm2",
              "yield_law": "yield_law"}


@dataclass(frozen=True)
class FEOptions:
    """Choices of the 2-D FE model (Sections 5.2-5.5).

    Parameters
    ----------
    element : {"p1", "p2"}
        3-node triangles (the thesis) or 6-node triangles (less stiff in bending).
    load_model : {"uniform", "normal"}
        Uniform tractions in the force direction, or a pressure normal to the
        contact arc with the same resultant (Section 5.4's "pressure loads";
        P1 only).
    max_area_mm2 : float, optional
        Target element area, mm^2 (None: the mesher's default).
    yield_law : str, optional
        Name of the yield-stress law (None: the FE default).
    """

    element: str = "p1"
    load_model: str = "uniform"
    max_area_mm2: float | None = None
    yield_law: str | None = None

    def __post_init__(self) -> None:
        if self.element not in ELEMENTS:
            raise InputError(f"the FE element must be 'p1' or 'p2', got {self.element!r}")
        if self.load_model not in LOAD_MODELS:
            raise InputError(f"the FE load model must be 'uniform' or 'normal', got {self.load_model!r}")
        if self.load_model == "normal" and self.element != "p1":
            raise InputError("the normal-pressure load model is implemented for P1 elements only; "
                             "use element p1 or the uniform load model")
        from hipfrac_core.femur.mesh import check_max_area  # triangle, matplotlib: only when options are made

        check_max_area(self.max_area_mm2)  # refused before any computing (the size cap comes at meshing)

    def flat(self) -> dict[str, Any]:
        """The record's and the case hash's spelling (``fe_element``, ...; see the module doc)."""
        return {_FLAT_KEYS[f.name]: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def from_flat(cls, d: Mapping[str, Any]) -> "FEOptions":
        """From :meth:`flat` keys (missing keys take the defaults)."""
        return cls(**{f: d[k] for f, k in _FLAT_KEYS.items() if k in d})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _default_prior() -> dict:
    # the ensemble package is heavy (scipy.stats, SALib): imported only for a case that asks for an ensemble
    from hipfrac_core.body.fall_prior import FallPrior

    return FallPrior.default().resolved().to_dict()


@dataclass(frozen=True)
class AssessOptions:
    """Choices of every step of a case (all recorded in the assessment).

    ``body_level``: :class:`hipfrac_core.body.level.BodyLevelOptions` (None =
    its defaults).  ``fe``: :class:`FEOptions`.  ``nonsubject_specific``: also
    run the Kroonenberg / Yoshikawa fixed-head cases; ``tscore_reference``:
    key of :data:`hipfrac_core.tscore.REFERENCES`; ``hip_spacing_mm`` /
    ``whole_body_spacing_mm`` / ``side``: overrides for images that lack them;
    ``include_identifiers``: read DICOM identifiers (not part of the case).

    Fall ensemble: ``ensemble_n`` members (None = no ensemble, an integer >= 2
    otherwise), ``ensemble_seed`` (integer >= 0) and ``fall_prior`` (the
    *resolved* prior as a plain dict, :meth:`hipfrac_core.ensemble.FallPrior.to_dict`).
    With ``ensemble_n`` set and no prior given, the default prior is resolved
    here, so every front end names the same case by the same hash.  They enter
    the case hash only when ``ensemble_n`` is set, so a case without an
    ensemble keeps the hash it had before these fields existed.
    """

    body_level: BodyLevelOptions | None = None
    fe: FEOptions = field(default_factory=FEOptions)
    nonsubject_specific: bool = True
    tscore_reference: str = "nhanes3-neck-female"
    hip_spacing_mm: float | None = None
    whole_body_spacing_mm: float | None = None
    side: str | None = None
    include_identifiers: bool = False
    ensemble_n: int | None = None
    ensemble_seed: int = 0
    fall_prior: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        from hipfrac_core.tscore import REFERENCES

        n, seed = self.ensemble_n, self.ensemble_seed
        if n is not None and (isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 2):
            raise InputError(f"ensemble_n must be None or an integer >= 2 (falls), got {n!r}")
        if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
            raise InputError(f"ensemble_seed must be an integer >= 0, got {seed!r}")
        if self.fall_prior is not None and not isinstance(self.fall_prior, Mapping):
            raise InputError(f"fall_prior must be None or a dict (FallPrior.to_dict()), got "
                             f"{type(self.fall_prior).__name__}")
        if not isinstance(self.fe, FEOptions):
            raise InputError(f"fe must be FEOptions, got {type(self.fe).__name__}")
        if self.tscore_reference not in REFERENCES:
            raise InputError(f"tscore_reference must be one of {sorted(REFERENCES)}, got {self.tscore_reference!r}")
        if n is not None and self.fall_prior is None:  # one case, one hash: None means the default prior
            object.__setattr__(self, "fall_prior", _default_prior())

    def replace(self, **changes: Any) -> "AssessOptions":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """Plain JSON: the FE options flat (:meth:`FEOptions.flat`), the body-level options typed."""
        from hipfrac_core.assessment_record import si_suffixes

        d: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            if f.name == "fe":
                d.update(self.fe.flat())
            else:
                d[f.name] = getattr(self, f.name)
        bl = self.body_level
        d["body_level"] = None if bl is None else {"type": type(bl).__qualname__,
                                                   "value": si_suffixes(dataclasses.asdict(bl))}
        return d

    @classmethod
    def from_dict(cls, d: Mapping) -> "AssessOptions":
        """From :meth:`to_dict` (also records written before :class:`FEOptions` existed: the same keys)."""
        from hipfrac_core.assessment_record import options_from_dict

        d = dict(d)
        fe = FEOptions.from_flat({k: d.pop(k) for k in list(d) if k in _FLAT_KEYS.values()})
        return options_from_dict(cls, {**d, "fe": fe})

    def model_options(self) -> dict:
        """The options that can change a number (the case hash's part): all but the report's identifiers."""
        from hipfrac_core.assessment_record import si_suffixes

        d = self.to_dict()
        d.pop("include_identifiers", None)
        if d.get("fe_load_model") == "uniform":  # the default: the hash of the case as before the option existed
            d.pop("fe_load_model")
        if d.get("ensemble_n") is None:  # no ensemble: the hash of the case as before these options existed
            for k in ("ensemble_n", "ensemble_seed", "fall_prior"):
                d.pop(k, None)
        if d["body_level"] is None:  # None means the defaults: the same case as giving them
            d["body_level"] = {"type": BodyLevelOptions.__qualname__,
                               "value": si_suffixes(dataclasses.asdict(BodyLevelOptions()))}
        return d
