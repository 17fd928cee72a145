"""The fall a result was computed with, in words, and whether it is the thesis's standard fall.

One copy for every front end: the report (PDF, HTML and report.json's
``fall_conditions``) and the GUI's Stress step list the same rows and say
"standard" only when the body-level options are the thesis's defaults --
the initial conditions of a sideways fall from standing of Section 4.2
(:data:`hipfrac_core.body.fall.THESIS_INITIAL_CONDITIONS`) and every other
default of :class:`~hipfrac_core.body.level.BodyLevelOptions` and
:class:`~hipfrac_core.body.fall.FallOptions`.  Otherwise the words say
"one sideways fall with the conditions listed under Fall conditions".

Every row cites the thesis section its condition comes from.  Units are in
the words: angles in deg, rates in deg/s, heights in m, the hip stiffness K
in kN/m and the damping C in kN·s/m.
"""
from __future__ import annotations

import dataclasses
from pathlib import PurePath
from typing import Any

from hipfrac_core.body.fall import FallOptions
from hipfrac_core.body.level import BodyLevelOptions

__all__ = ["FALL_CONDITIONS_TITLE", "TORQUE_WORDS", "KC_WORDS", "CONTACT_WORDS", "is_standard_fall",
           "fall_conditions", "fall_conditions_record", "standard_of", "fall_heading", "the_single_fall",
           "single_fall_label"]

#: Title of the section (the report) and of the box (the GUI's Stress step).
FALL_CONDITIONS_TITLE = "Fall conditions"

#: Joint torque models (FallOptions.torques) in words; the thesis's joint moments are Eq. 4.4's right-hand side.
TORQUE_WORDS = {"passive": "passive joints (no joint moments)", "stiffness": "joint stiffness around the start posture",
                "recorded": "from a recording"}
#: Body parameter of the K and C correlations (BodyLevelOptions.kc_source), Tables 4.1/4.2.
KC_WORDS = {"stt": "soft-tissue thickness", "bw": "body weight", "bh": "body height", "bmi": "body mass index"}
#: The impact instant (FallOptions.contact).
CONTACT_WORDS = {"surface": "when the lateral surface of the hip reaches the ground",
                 "angle": "when the leg angle α exceeds ε"}

#: Model and numerical settings not given a row of their own: words and unit, when changed from the default.
_OTHER_SETTINGS = {
    ("fall", "stiffness_scale"): ("joint stiffness scale", ""),
    ("fall", "damping_ratio"): ("joint damping ratio", ""),
    ("fall", "recording_method"): ("fit of the recording", ""),
    ("fall", "start_from_recording"): ("start from the recording", ""),
    ("fall", "drop_posture"): ("drop posture", ""),
    ("fall", "method"): ("integrator", ""),
    ("fall", "rtol"): ("relative tolerance", ""),
    ("fall", "atol"): ("absolute tolerance", ""),
    ("fall", "t_max_s"): ("longest simulated fall", " s"),
    ("fall", "sample_rate_hz"): ("sample rate", " Hz"),
    ("body", "dt_s"): ("impact time step (Eq. 4.15)", " s"),
}

_STANDARD_HEADING = "The thesis's standard sideways fall (Section 4.2 initial conditions, default model options)"
_CHANGED_HEADING = ("Changed from the thesis's defaults (Section 4.2 initial conditions, default model options): "
                    "the results are for the fall below")


def is_standard_fall(options: BodyLevelOptions | None) -> bool:
    """Whether ``options`` are the thesis's standard fall: Section 4.2's initial conditions and every default.

    Parameters
    ----------
    options : BodyLevelOptions or None
        The body-level options of a case; None means the defaults.

    Returns
    -------
    bool
        True only when every field equals the default of
        :class:`BodyLevelOptions` (and of its :class:`FallOptions`).

    Examples
    --------
    >>> is_standard_fall(None), is_standard_fall(BodyLevelOptions())
    (True, True)
    >>> is_standard_fall(BodyLevelOptions(fall=FallOptions(alpha_deg=15.0)))
    False
    """
    if options is None:
        return True
    try:
        return bool(options == BodyLevelOptions()) and dataclasses.asdict(options.fall) == dataclasses.asdict(FallOptions())
    except (TypeError, ValueError):  # something not comparable (a recording's arrays): not the default
        return False


def _recording_words(f: FallOptions, recording_name: str | None) -> str:
    if recording_name:
        return f" ({recording_name})"
    rec = f.recording
    if isinstance(rec, (str, PurePath)):
        return f" ({PurePath(rec).name})"  # the file's name only: a report carries no paths
    if rec is None:
        return " (the thesis volunteer's recorded fall, Eqs. 4.5-4.7)"
    return ""


def _other_settings(bl: BodyLevelOptions) -> list[str]:
    """The settings without a row of their own that differ from the defaults, in words."""
    default_bl, default_fall = BodyLevelOptions(), FallOptions()
    out = []
    for (where, name), (words, unit) in _OTHER_SETTINGS.items():
        obj, ref = (bl.fall, default_fall) if where == "fall" else (bl, default_bl)
        v, d = getattr(obj, name, None), getattr(ref, name, None)
        try:
            same = bool(v == d)
        except (TypeError, ValueError):
            same = False
        if not same:
            shown = "yes" if v is True else "no" if v is False else f"{v:g}" if isinstance(v, float) else str(v)
            out.append(f"{words} {shown}{unit}")
    return out


def fall_conditions(options: BodyLevelOptions | None, *,
                    recording_name: str | None = None) -> tuple[bool, list[tuple[str, str]]]:
    """The conditions a fall was simulated with, as (label, words) rows, and whether they are the standard fall.

    Parameters
    ----------
    options : BodyLevelOptions or None
        The body-level options of the case (None: the defaults).
    recording_name : str, optional
        File name of the fall recording, shown with torques from a recording
        (a recording given as a path shows its file name without one).

    Returns
    -------
    standard : bool
        :func:`is_standard_fall` of ``options``.
    rows : list of (str, str)
        Label and words of each condition, units in the words (deg, deg/s,
        m, kN/m, kN·s/m), each citing its thesis section: where the fall
        starts (Section 4.2, or a protected drop of Section 4.4), the initial
        angles and rates (Section 4.2), the trunk angle κ (Section 4.2), the
        joint torques (Section 4.2, Eq. 4.4), the impact instant (Section
        4.2), the hip stiffness K and damping C (Section 4.3.2, Tables
        4.1/4.2) and, only when changed, the other model settings (Sections
        4.2-4.3).

    Examples
    --------
    >>> standard, rows = fall_conditions(BodyLevelOptions(fall=FallOptions(alpha_deg=15.0)))
    >>> standard, dict(rows)["Initial angles α, β, γ"]
    (False, '15, 4.13, 12.7 deg (Section 4.2)')
    """
    bl = options if options is not None else BodyLevelOptions()
    f = bl.fall
    torques = f.torques if isinstance(f.torques, str) else "given"  # a callable tau(t, q, qd)
    from_recording = torques == "recorded" and bool(f.start_from_recording)  # simulate_fall starts from it
    rows: list[tuple[str, str]] = []
    if f.drop_height_m is not None:
        rows.append(("Fall from", f"a protected drop from {f.drop_height_m:g} m hip height, released from rest "
                                  "(Section 4.4)"))
    else:
        rows.append(("Fall from", "standing (Section 4.2)"))
    if from_recording:
        rows.append(("Initial angles and rates", "the recording's first instant (Section 4.2, Eqs. 4.5-4.7)"))
    elif f.drop_height_m is None:
        rows.append(("Initial angles α, β, γ", f"{f.alpha_deg:g}, {f.beta_deg:g}, {f.gamma_deg:g} deg "
                                               "(Section 4.2)"))
        rows.append(("Initial rates dα/dt, dβ/dt, dγ/dt",
                     f"{f.alpha_rate_deg_s:g}, {f.beta_rate_deg_s:g}, {f.gamma_rate_deg_s:g} deg/s (Section 4.2)"))
    rows.append(("Trunk angle κ", f"{f.kappa_deg:g} deg, constant during the fall (Section 4.2)"))
    words = TORQUE_WORDS.get(torques, "a given torque function")
    if torques == "recorded":
        words += _recording_words(f, recording_name)
    rows.append(("Joint torques", f"{words} (Section 4.2, Eq. 4.4)"))
    contact = CONTACT_WORDS.get(f.contact, str(f.contact))
    if f.contact == "angle" and f.epsilon_deg is not None:
        contact += f" = {f.epsilon_deg:g} deg"
    rows.append(("Impact instant", f"{contact} (Section 4.2)"))
    if bl.stiffness_n_per_m is not None:
        rows.append(("Hip stiffness K, damping C", f"given: {bl.stiffness_n_per_m / 1e3:g} kN/m, "
                                                   f"{(bl.damping_n_s_per_m or 0.0) / 1e3:g} kN·s/m "
                                                   "(Section 4.3.2)"))
    else:
        rows.append(("Hip stiffness K, damping C", f"from the {KC_WORDS.get(bl.kc_source, 'chosen')} correlations "
                                                   "(Section 4.3.2, Tables 4.1/4.2)"))
    other = _other_settings(bl)
    if other:
        rows.append(("Other model settings", "changed from the defaults: " + "; ".join(other)
                     + " (Sections 4.2-4.3)"))
    return is_standard_fall(options), rows


def fall_conditions_record(options: BodyLevelOptions | None, *, recording_name: str | None = None) -> dict[str, Any]:
    """report.json's ``fall_conditions``: ``{"standard": bool, "rows": [[label, words], ...]}`` (:func:`fall_conditions`).

    >>> fall_conditions_record(None)["standard"]
    True
    """
    standard, rows = fall_conditions(options, recording_name=recording_name)
    return {"standard": bool(standard), "rows": [[label, words] for label, words in rows]}


def standard_of(rep: dict) -> bool:
    """Whether a report dict's fall is the standard one (its ``fall_conditions.standard``).

    A dict without ``fall_conditions`` is not known to be the standard fall: False.

    >>> standard_of({"fall_conditions": {"standard": True, "rows": []}}), standard_of({})
    (True, False)
    """
    return bool(((rep or {}).get("fall_conditions") or {}).get("standard", False))


def fall_heading(standard: bool) -> str:
    """The sentence above the conditions: the thesis's standard fall, or changed from its defaults.

    >>> "standard" in fall_heading(False)
    False
    """
    return _STANDARD_HEADING if standard else _CHANGED_HEADING


def the_single_fall(standard: bool) -> str:
    """The one fall of the FRI table, as a phrase: standard only for the thesis's defaults.

    >>> the_single_fall(True)
    'one standard sideways fall (thesis Section 4.2)'
    >>> the_single_fall(False)
    'one sideways fall with the conditions listed under Fall conditions'
    """
    return ("one standard sideways fall (thesis Section 4.2)" if standard
            else f"one sideways fall with the conditions listed under {FALL_CONDITIONS_TITLE}")


def single_fall_label(standard: bool) -> str:
    """Short label of the single fall (a legend's, a column's): "standard single fall" or "single fall".

    >>> single_fall_label(True), single_fall_label(False)
    ('standard single fall', 'single fall')
    """
    return "standard single fall" if standard else "single fall"
