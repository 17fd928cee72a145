"""Mass, centre of mass and moment of inertia of one link from pixel masses (thesis Eqs. 4.2-4.3).

This is the estimator's step from the pixel masses ``rho_i = CC P_i`` of a
whole-body DXA image (Eq. 4.2) to the link parameters the fall model needs
(Table 6.1): ``m_k = sum rho_i``, the centre of mass ``r_k = sum rho_i r_i / m_k``
and the moment of inertia of Eq. (4.3) -- taken about the link's own centre of
mass, not about the distal end as printed (errata: Table 6.1's inertias are
centroidal, which the Lagrangian of Appendix A needs); the distal-end moment
is reported too.

It lives in the body level, beside :mod:`hipfrac_core.body.from_dxa`, which
is its only user in the pipeline.  The whole-body phantom computes its ground
truth with its own implementation (second-moment tensor and the
parallel-axis theorem, :mod:`hipfrac_core.phantoms.whole_body`), so a wrong
formula here makes the phantom acceptance tests fail instead of being
copied into the truth.

Units: SI (kg, m, kg m^2).
"""
from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["link_parameters"]


def link_parameters(mass_px_kg: np.ndarray, x_m: np.ndarray, z_m: np.ndarray,
                    distal_m, proximal_m) -> dict[str, Any]:
    """Mass, CoM and inertia of one link from pixel masses (Eq. 4.3, CoM form per errata).

    Parameters
    ----------
    mass_px_kg : ndarray (n,)
        Pixel masses rho_i of the link's pixels, kg (Eq. 4.2).
    x_m, z_m : ndarray (n,)
        Pixel centres in m (any in-plane frame).
    distal_m, proximal_m : (x, z) in m
        The link's distal and proximal end points (joint centres; for the
        shank the distal end is the sole below the ankles, for the trunk the
        proximal end is the top of the head).

    Returns
    -------
    dict
        ``mass_kg`` (m_k = sum rho_i), ``length_m`` (|proximal - distal|),
        ``com_m`` (the CoM r_k = sum rho_i r_i / m_k projected on the link
        axis, measured from the distal end: the thesis's l'),
        ``com_xz_m`` (the CoM in the input frame, m),
        ``inertia_kg_m2`` = sum rho_i |r_i - r_k|^2 (in-plane, about the
        antero-posterior axis through the CoM -- the axis about which the
        links rotate in a sideways fall; depth does not enter this moment,
        so the projection loses nothing), ``inertia_distal_kg_m2`` (about
        the distal end, the printed form of Eq. 4.3),
        ``com_offset_m`` (perpendicular distance of the CoM from the axis) and
        the two parts of the centroidal moment, ``inertia_along_axis_part_kg_m2``
        = sum rho_i s_i^2 (s along the link) and ``inertia_across_axis_part_kg_m2``
        = sum rho_i n_i^2 (n across it, in the image plane).  For a rotation in
        the sagittal plane the needed moment would be sum rho_i (s_i^2 + d_i^2)
        with d the antero-posterior depth, which a projection cannot give; the
        along-axis part is then a lower bound.

    Examples
    --------
    >>> m = np.array([1.0, 1.0]); x = np.array([0.0, 0.0]); z = np.array([0.1, 0.3])
    >>> d = link_parameters(m, x, z, (0.0, 0.0), (0.0, 0.4))
    >>> d["mass_kg"], round(d["com_m"], 6), round(d["inertia_kg_m2"], 6), round(d["inertia_distal_kg_m2"], 6)
    (2.0, 0.2, 0.02, 0.1)
    """
    m = np.asarray(mass_px_kg, dtype=float)
    x = np.asarray(x_m, dtype=float)
    z = np.asarray(z_m, dtype=float)
    mk = float(m.sum())
    cx, cz = float((m * x).sum() / mk), float((m * z).sum() / mk)
    d = np.asarray(distal_m, dtype=float)
    p = np.asarray(proximal_m, dtype=float)
    axis = p - d
    length = float(np.hypot(*axis))
    u = axis / length
    rel = np.array([cx, cz]) - d
    com = float(rel @ u)
    off = float(abs(rel[0] * u[1] - rel[1] * u[0]))
    ds = (x - cx) * u[0] + (z - cz) * u[1]  # offset along the link axis
    dn = (x - cx) * u[1] - (z - cz) * u[0]  # offset across it, in the image plane
    inertia_along = float((m * ds**2).sum())
    inertia_across = float((m * dn**2).sum())
    inertia = inertia_along + inertia_across  # = sum m |r - r_k|^2
    inertia_distal = float((m * ((x - d[0]) ** 2 + (z - d[1]) ** 2)).sum())
    return {
        "mass_kg": mk,
        "length_m": length,
        "com_m": com,
        "com_offset_m": off,
        "com_xz_m": (cx, cz),
        "inertia_kg_m2": inertia,
        "inertia_distal_kg_m2": inertia_distal,
        "inertia_along_axis_part_kg_m2": inertia_along,
        "inertia_across_axis_part_kg_m2": inertia_across,
    }
