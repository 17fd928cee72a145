"""Unit conversions at the boundary of the core.

Inside ``hipfrac_core`` every quantity is SI (m, kg, s, N, Pa, rad); image
spacing arrives in mm and areal BMD in g/cm^2 because that is what scanners
and clinicians use.  These helpers are the only place such factors live.

>>> mm_to_m(25.0)
0.025
>>> round(deg_to_rad(180.0), 6)
3.141593
"""
from __future__ import annotations

import math

import numpy as np

__all__ = [
    "G",
    "mm_to_m",
    "m_to_mm",
    "cm_to_m",
    "deg_to_rad",
    "rad_to_deg",
    "mpa_to_pa",
    "pa_to_mpa",
    "kn_per_m_to_n_per_m",
    "kn_s_per_m_to_n_s_per_m",
    "g_cm2_to_kg_m2",
    "g_cm3_to_kg_m3",
    "bmi",
    "unit_of",
    "format_size",
    "format_sizes",
]

#: Unit suffixes of the core's names, longest first, and how a person writes them.
_SUFFIX_UNITS = (("_n_s_per_m", "N s/m"), ("_n_per_m", "N/m"), ("_g_cm2", "g/cm^2"), ("_g_cm3", "g/cm^3"),
                 ("_kg_m2", "kg/m^2"), ("_deg_s", "deg/s"), ("_m_s", "m/s"), ("_years", "years"), ("_mm2", "mm^2"),
                 ("_mm", "mm"), ("_deg", "deg"), ("_kg", "kg"), ("_px", "px"), ("_m", "m"), ("_s", "s"),
                 ("_n", "N"))


def unit_of(name: str) -> str:
    """The unit a name's suffix says, as a person writes it ('' if none).

    >>> unit_of("neck_abmd_g_cm2"), unit_of("head_radius_mm"), unit_of("stiffness_n_per_m"), unit_of("sex")
    ('g/cm^2', 'mm', 'N/m', '')
    """
    for suffix, unit in _SUFFIX_UNITS:
        if name.endswith(suffix):
            return unit
    return ""

#: Standard gravity in m/s^2 (the thesis uses 9.81).
G = 9.81


def mm_to_m(x):
    """Millimetres to metres."""
    return np.asarray(x, dtype=float) * 1e-3 if np.ndim(x) else float(x) * 1e-3


def m_to_mm(x):
    """Metres to millimetres."""
    return np.asarray(x, dtype=float) * 1e3 if np.ndim(x) else float(x) * 1e3


def cm_to_m(x):
    """Centimetres to metres."""
    return np.asarray(x, dtype=float) * 1e-2 if np.ndim(x) else float(x) * 1e-2


def deg_to_rad(x):
    """Degrees to radians."""
    return np.deg2rad(x) if np.ndim(x) else math.radians(x)


def rad_to_deg(x):
    """Radians to degrees."""
    return np.rad2deg(x) if np.ndim(x) else math.degrees(x)


def mpa_to_pa(x):
    """Megapascal to pascal."""
    return np.asarray(x, dtype=float) * 1e6 if np.ndim(x) else float(x) * 1e6


def pa_to_mpa(x):
    """Pascal to megapascal."""
    return np.asarray(x, dtype=float) * 1e-6 if np.ndim(x) else float(x) * 1e-6


def kn_per_m_to_n_per_m(x):
    """Stiffness kN/m (Tables 4.1/4.2) to N/m."""
    return float(x) * 1e3


def kn_s_per_m_to_n_s_per_m(x):
    """Damping kN s/m (Tables 4.1/4.2) to N s/m."""
    return float(x) * 1e3


def g_cm2_to_kg_m2(x):
    """Areal density g/cm^2 to kg/m^2 (factor 10)."""
    return np.asarray(x, dtype=float) * 10.0 if np.ndim(x) else float(x) * 10.0


def g_cm3_to_kg_m3(x):
    """Volumetric density g/cm^3 to kg/m^3 (factor 1000)."""
    return np.asarray(x, dtype=float) * 1e3 if np.ndim(x) else float(x) * 1e3


def bmi(*, mass_kg: float, height_m: float) -> float:
    """Body-mass index in kg/m^2.

    >>> round(bmi(mass_kg=62.0, height_m=1.60), 2)
    24.22
    """
    if mass_kg <= 0 or height_m <= 0:
        raise ValueError(
            f"bmi needs positive mass_kg and height_m, got mass_kg={mass_kg!r}, height_m={height_m!r}"
        )
    return mass_kg / height_m**2


#: Binary size units (IEC 80000-13): 1 KiB = 1024 B, 1 MiB = 1024 KiB, ...
_SIZE_UNITS = ("B", "KiB", "MiB", "GiB", "TiB")


def _size_unit(n_bytes: float) -> int:
    k = 0
    while k < len(_SIZE_UNITS) - 1 and abs(n_bytes) >= 1024 ** (k + 1):
        k += 1
    return k


def _in_unit(n_bytes: float, k: int, digits: int) -> str:
    if k == 0:
        return f"{int(n_bytes)} B"
    return f"{n_bytes / 1024**k:.{digits}f} {_SIZE_UNITS[k]}"


def format_size(n_bytes: float) -> str:
    """A size in bytes as every message of hipfrac writes it: binary units, one decimal.

    The one formatter of sizes (the CLI's, the loader's and the GUI's
    messages): binary units (1 MiB = 2**20 bytes), the largest unit the
    size reaches, one decimal; bytes as a whole number.

    >>> format_size(64 * 2**20), format_size(67_300_000), format_size(8 * 2**20)
    ('64.0 MiB', '64.2 MiB', '8.0 MiB')
    >>> format_size(512), format_size(50_000), format_size(3 * 2**30)
    ('512 B', '48.8 KiB', '3.0 GiB')
    """
    return _in_unit(n_bytes, _size_unit(n_bytes), 1)


def format_sizes(size: float, limit: float) -> tuple[str, str]:
    """A size and the limit it is compared with, in the limit's unit, told apart.

    Both are written in the unit :func:`format_size` writes ``limit`` in,
    with as many decimals as it takes (up to three) for two different sizes
    to read differently; beyond that the exact byte counts are added.

    >>> format_sizes(67_300_000, 64 * 2**20)
    ('64.2 MiB', '64.0 MiB')
    >>> format_sizes(64 * 2**20 + 2**11, 64 * 2**20)
    ('64.002 MiB', '64.000 MiB')
    >>> format_sizes(64 * 2**20 + 1, 64 * 2**20)
    ('64.000 MiB (67,108,865 bytes)', '64.000 MiB (67,108,864 bytes)')
    >>> format_sizes(100 * 2**20, 64 * 2**20)
    ('100.0 MiB', '64.0 MiB')
    """
    k = _size_unit(limit)
    for digits in (1, 2, 3):
        a, b = _in_unit(size, k, digits), _in_unit(limit, k, digits)
        if a != b or size == limit or k == 0:
            return a, b
    return f"{a} ({int(size):,} bytes)", f"{b} ({int(limit):,} bytes)"
