"""``hipfrac fall``: sideways fall, peak impact force and joint force (thesis Chapter 4).

Subject (one of): ``--subject thesis-1|thesis-2|thesis-3`` (Table 6.1, with
its own sex, height and mass); ``--segments FILE.json`` (a BodySegments
JSON, e.g. from ``hipfrac body --out``); ``--whole-body IMAGE --sex --height
--weight`` (segments from a whole-body DXA; when they cannot be found there
the fall runs on de Leva proportions and says so); or ``--sex --height
--weight`` (de Leva 1996).  Every route goes through the one body rule of
:mod:`hipfrac_core.body.route`; the route is printed and is ``route`` in the
JSON.  Options are in the units their metavars say (mm, deg, deg/s); the
core gets SI.  Only the light core modules are imported (the dynamics
inside :func:`run`), so ``hipfrac --help`` stays fast.
"""
from __future__ import annotations

import argparse

from hipfrac_core.cli.common import emit_json, load_cli_image, mm_option_m, positive_number, stt_option_m
from hipfrac_core.errors import InputError

__all__ = ["register", "run", "HELP_DEFAULTS", "core_help_defaults"]

#: Fall options -> the key of their default in the core: the initial
#: conditions are ``THESIS_INITIAL_CONDITIONS`` (Section 4.2), the rest
#: :class:`~hipfrac_core.body.fall.FallOptions` field defaults.
_INITIAL = {"alpha": "alpha_deg", "beta": "beta_deg", "gamma": "gamma_deg", "alpha_rate": "alpha_rate_deg_s",
            "beta_rate": "beta_rate_deg_s", "gamma_rate": "gamma_rate_deg_s"}
_FALL_FIELDS = {"kappa": "kappa_deg", "torques": "torques", "contact": "contact", "t_max": "t_max_s",
                "drop_height": "drop_height_m", "recording": "recording"}


#: The core's defaults as ``--help`` shows them, kept here so that ``hipfrac fall --help`` does not import
#: the dynamics (about 0.5 s: sympy-generated equations, scipy's integrators).  The values are the core's:
#: :func:`core_help_defaults` reads them from the core and ``tests/test_public_api.py`` checks the two agree.
HELP_DEFAULTS = {"alpha": "9.78", "beta": "4.13", "gamma": "12.7", "alpha_rate": "46.9", "beta_rate": "23.5",
                 "gamma_rate": "37.2", "kappa": "0", "torques": "passive", "contact": "surface", "t_max": "2",
                 "kc": "stt"}


def core_help_defaults() -> dict[str, str]:
    """:data:`HELP_DEFAULTS` computed from the core (imports the dynamics; for the test that keeps them equal)."""
    import dataclasses

    from hipfrac_core.body.fall import THESIS_INITIAL_CONDITIONS, FallOptions
    from hipfrac_core.body.level import BodyLevelOptions

    def text(v) -> str:
        return f"{v:g}" if isinstance(v, float) else str(v)

    out = {dest: text(THESIS_INITIAL_CONDITIONS[key]) for dest, key in _INITIAL.items()}
    fall = {f.name: f.default for f in dataclasses.fields(FallOptions)}
    out.update({dest: text(fall[_FALL_FIELDS[dest]]) for dest in ("kappa", "torques", "contact", "t_max")})
    out["kc"] = text(next(f.default for f in dataclasses.fields(BodyLevelOptions) if f.name == "kc_source"))
    return out


class _CoreDefaultsHelp(argparse.HelpFormatter):
    """Shows the core's defaults (:data:`HELP_DEFAULTS`) in ``--help``."""

    def _get_help_string(self, action):  # the hook argparse's own ArgumentDefaultsHelpFormatter uses
        text = action.help or ""
        if action.dest in _INITIAL:
            return f"{text} (default {HELP_DEFAULTS[action.dest]}, Section 4.2)"
        if action.dest in HELP_DEFAULTS:
            return f"{text} (default {HELP_DEFAULTS[action.dest]})"
        return text


def register(sub) -> None:
    p = sub.add_parser(
        "fall", help="sideways-fall dynamics: impact velocity, peak impact force, joint force",
        formatter_class=_CoreDefaultsHelp,
        description="3-link Lagrangian sideways fall (Eq. A.13) to the impact instant, spring-damper hip "
                    "impact (Eq. 4.13) and impulse-momentum joint force (Eq. 4.15).  Body height in m, mass "
                    "in kg, STT and hip width in mm, angles in deg; the JSON is in SI units.")
    s = p.add_argument_group("subject (one of --subject, --segments, --whole-body, or --sex --height --weight)")
    s.add_argument("--subject", choices=("thesis-1", "thesis-2", "thesis-3"),
                   help="a volunteer of thesis Table 6.1 (with its own sex, height and mass)")
    s.add_argument("--segments", metavar="FILE.json",
                   help="body segments JSON (BodySegments.to_dict, e.g. from `hipfrac body --out`)")
    s.add_argument("--whole-body", metavar="IMAGE", help="whole-body DXA image (needs --sex --height --weight)")
    s.add_argument("--spacing-mm", type=positive_number("mm"), metavar="MM",
                   help="pixel spacing of the --whole-body image, mm (overrides the file's)")
    s.add_argument("--sex", choices=("female", "male"))
    s.add_argument("--height", type=float, metavar="M", help="body height, m")
    s.add_argument("--weight", type=float, metavar="KG", help="body mass, kg")
    s.add_argument("--stt", type=float, metavar="MM", help="measured trochanteric soft-tissue thickness, mm")
    s.add_argument("--hip-width", type=positive_number("mm"), metavar="MM",
                   help="measured hip width at the trochanters, mm")
    f = p.add_argument_group("fall")
    for name, unit in (("alpha", "deg"), ("beta", "deg"), ("gamma", "deg"),
                       ("alpha-rate", "deg/s"), ("beta-rate", "deg/s"), ("gamma-rate", "deg/s")):
        f.add_argument(f"--{name}", type=float, default=None, metavar=unit.upper().replace("/", "_"),
                       help=f"initial {name.replace('-', ' ')}, {unit}")
    f.add_argument("--kappa", type=float, default=None, metavar="DEG", help="constant trunk angle kappa, deg")
    f.add_argument("--torques", choices=("passive", "stiffness", "recorded"), default=None,
                   help="joint torque model (passive is the worst case)")
    f.add_argument("--recording", metavar="FILE.csv",
                   help="recorded fall for --torques recorded: t_s + alpha/beta/gamma_(rad|deg), or t_s + "
                        "ankle/knee/hip/head_x/y/z_m markers (default: the thesis polynomial of a thesis subject)")
    f.add_argument("--contact", choices=("surface", "angle"), default=None,
                   help="impact instant: hip skin surface reaches the ground, or alpha > epsilon")
    f.add_argument("--drop-height", type=float, metavar="M",
                   help="protected fall: hip contact surface this high above ground, released from rest")
    f.add_argument("--t-max", type=float, default=None, metavar="S", help="maximum simulated time, s")
    k = p.add_argument_group("impact (--kc, or --stiffness with --damping)")
    k.add_argument("--kc", choices=("stt", "bw", "bh", "bmi"), default=None,
                   help="body parameter of the K/C correlations of Tables 4.1/4.2")
    k.add_argument("--stiffness", type=float, metavar="N_PER_M", help="hip stiffness K, N/m (with --damping)")
    k.add_argument("--damping", type=float, metavar="N_S_PER_M", help="hip damping C, N s/m (with --stiffness)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run)


def _opt(name: str) -> str:
    return "--" + name.replace("_", "-")


def _check_conflicts(args) -> None:
    """Refuse option combinations that contradict each other (one line naming them)."""
    sources = [n for n in ("subject", "segments", "whole_body") if getattr(args, n)]
    if len(sources) > 1:
        raise InputError(f"give one subject source, got {' and '.join(_opt(n) for n in sources)}")
    given = [_opt(n) for n in ("sex", "height", "weight") if getattr(args, n) is not None]
    if args.subject and given:
        raise InputError(f"--subject {args.subject} is a thesis volunteer with its own sex, height and mass "
                         f"(Table 6.1); drop {', '.join(given)}")
    if args.segments and given:
        raise InputError(f"--segments {args.segments} holds the body's own sex, height and mass; "
                         f"drop {', '.join(given)}")
    if args.spacing_mm is not None and not args.whole_body:
        raise InputError("--spacing-mm is the pixel spacing of the --whole-body image; there is no --whole-body")
    if args.recording and args.torques != "recorded":
        raise InputError(f"--recording {args.recording} needs --torques recorded "
                         f"(got --torques {args.torques or 'passive (the default)'})")
    if (args.stiffness is None) != (args.damping is None):
        have, need = ("--stiffness", "--damping") if args.damping is None else ("--damping", "--stiffness")
        raise InputError(f"{have} needs {need} too: give the hip stiffness K and damping C together, or neither")
    if args.stiffness is not None and args.kc is not None:
        raise InputError(f"--kc {args.kc} chooses the K/C correlation, --stiffness/--damping give K and C "
                         "directly; give one of them")


def _body_setup(args):
    """The fall model's body and its route (:class:`~hipfrac_core.body.route.BodySetup`) from the options.

    All routes use :mod:`hipfrac_core.body.route`: a thesis volunteer or a
    segments file via ``fixed_setup``, sex/height/weight via ``body_setup``,
    a whole-body image via :func:`hipfrac_core.pipeline.body_setup_for`
    (whose failed estimate falls back to de Leva with a warning).
    """
    from hipfrac_core.body.route import BodyRoute, body_setup, fixed_setup, with_measurements
    from hipfrac_core.body.segments import BodySegments, thesis_subject

    stt_m, hw_m = stt_option_m(args.stt), mm_option_m(args.hip_width)
    if args.subject:
        return fixed_setup(thesis_subject(args.subject), BodyRoute.THESIS_SUBJECT, stt_m=stt_m, hip_width_m=hw_m)
    if args.segments:
        return fixed_setup(BodySegments.from_json(args.segments), BodyRoute.SEGMENTS_FILE, stt_m=stt_m,
                           hip_width_m=hw_m)
    missing = [_opt(n) for n in ("sex", "height", "weight") if getattr(args, n) is None]
    if missing:
        if args.whole_body:
            raise InputError(f"--whole-body needs --sex, --height and --weight (missing {', '.join(missing)})")
        raise InputError("no subject: give --subject, --segments FILE.json, or --sex, --height and --weight "
                         f"(missing {', '.join(missing)})")
    # the de Leva body first: the core's range checks of height and mass (BodyParameterError), before any
    # image is read; it is also the body of the no-image route
    de_leva = body_setup(sex=args.sex, height_m=args.height, mass_kg=args.weight, stt_m=stt_m, hip_width_m=hw_m)
    if not args.whole_body:
        return de_leva
    from hipfrac_core.pipeline import body_setup_for

    img = load_cli_image(args.whole_body, scan_type="whole_body", spacing_mm=args.spacing_mm,
                         role="whole-body image (--whole-body)")
    setup = body_setup_for(sex=args.sex, height_m=args.height, mass_kg=args.weight, stt_m=stt_m, whole_body=img)
    return with_measurements(setup, hip_width_m=hw_m)


def _options(args):
    """BodyLevelOptions from the options given; the rest are the core's defaults."""
    from hipfrac_core.body.fall import THESIS_INITIAL_CONDITIONS, FallOptions
    from hipfrac_core.body.level import BodyLevelOptions

    initial = {**THESIS_INITIAL_CONDITIONS,
               **{key: getattr(args, dest) for dest, key in _INITIAL.items() if getattr(args, dest) is not None}}
    rest = {key: getattr(args, dest) for dest, key in _FALL_FIELDS.items() if getattr(args, dest) is not None}
    level = {}
    if args.kc is not None:
        level["kc_source"] = args.kc
    if args.stiffness is not None:
        level.update(stiffness_n_per_m=args.stiffness, damping_n_s_per_m=args.damping)
    return BodyLevelOptions(fall=FallOptions(**initial, **rest), **level)


def run(args) -> int:
    from hipfrac_core.body.level import run_body_level

    _check_conflicts(args)
    options = _options(args)  # checked (FallOptions, BodyLevelOptions) before any file is read
    setup = _body_setup(args)
    res = run_body_level(setup.body, options)
    d = res.to_dict()
    d["route"] = setup.route.value
    d["route_label"] = setup.route.label
    d["stt_source"] = setup.stt_source
    d["warnings"] = list(dict.fromkeys([*setup.warnings, *d["warnings"]]))
    if args.json:
        emit_json(d)
        return 0 if res else 1
    em = d["effective_mass_kg"]
    print(f"Sideways fall of {d['subject']} ({d['sex']}, {d['height_m']:.2f} m, {d['mass_kg']:.1f} kg, "
          f"STT {d['stt_m'] * 1e3:.1f} mm ({d['stt_source']}), hip width {d['hip_width_m'] * 1e3:.0f} mm)")
    print(f"  body: {d['route_label']}")
    print(f"  torques {d['torques']}, contact {d['contact']}, kappa {d['kappa_deg']:.1f} deg -> {d['termination']} "
          f"after {d['time_to_impact_s']:.3f} s")
    print(f"  impact posture alpha {d['impact_posture_deg']['alpha']:.1f}, beta {d['impact_posture_deg']['beta']:.1f}, "
          f"gamma {d['impact_posture_deg']['gamma']:.1f} deg")
    print(f"  hip vertical impact velocity   {d['impact_velocity_m_s']:8.3f} m/s")
    print(f"  effective mass upper/lower/total {em['upper']:.2f} / {em['lower']:.2f} / {em['total']:.2f} kg")
    print(f"  stiffness K {d['stiffness_N_per_m'] / 1e3:.2f} kN/m, damping C {d['damping_N_s_per_m']:.1f} N s/m "
          f"({d['kc_source']})")
    print(f"  peak impact force              {d['peak_impact_force_N']:8.1f} N at {d['time_to_peak_s'] * 1e3:.1f} ms")
    print(f"  joint force at peak            {d['joint_force_at_peak_N']:8.1f} N")
    e = d["empirical"]
    print(f"  empirical: Kroonenberg {e['kroonenberg_N']:.0f} N, Yoshikawa {e['yoshikawa_N']:.0f} N, "
          f"regression {e['regression_N']:.0f} N, Robinovitch-attenuated {e['robinovitch_N']:.0f} N")
    for w in d["warnings"]:
        print(f"  warning: {w}")
    return 0 if res else 1
