"""Real femur shapes (CT surfaces, not in the repo): projection, segmentation, phantom realism.

Skips when ``../shared/data/bones`` (relative to the repository root) is
absent.  Nothing made from the bones is written anywhere but pytest's tmp.
"""
from pathlib import Path

import numpy as np
import pytest

from hipfrac_core.femur.segmentation import segment_femur
from hipfrac_core.imaging.image import DXAImage
from hipfrac_core.phantoms.hip import PARAM_RANGES

BONES = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "bones"
pytestmark = [pytest.mark.slow, pytest.mark.skipif(not BONES.is_dir(), reason="../shared/data/bones is absent")]

CASES = [("LHDL_CT_femur_r.stl", "LHDL_CT_pelvis_no_sacrum.stl"), ("VAKHUM_CT_femur_r.stl", None)]


@pytest.fixture(scope="module", params=CASES, ids=[c[0].split("_")[0] for c in CASES])
def real(request):
    from hipfrac_core.phantoms.stl_projection import project_hip

    femur, pelvis = request.param
    pr = project_hip(BONES / femur, BONES / pelvis if pelvis else None)
    img = DXAImage.from_array(pr.pixels, spacing_mm=pr.spacing_mm, intensity="areal_bmd_g_cm2", scan_type="hip")
    return pr, segment_femur(img)


def test_real_femur_segments_and_matches_its_3d_head(real):
    pr, g = real
    assert g, (g.failed_step, g.reason)
    assert g.side == pr.side
    dc = np.hypot(*(np.asarray(g.head_center_px) - pr.head_center_px)) * pr.spacing_mm
    assert dc < 2.5
    assert g.head_radius_mm == pytest.approx(pr.head_radius_mm, abs=2.0)


def test_phantom_ranges_cover_real_anatomy(real):
    """The phantom's parameter ranges (issue 4 / errata) bracket what real femurs show."""
    pr, g = real
    lo, hi = PARAM_RANGES["head_radius_mm"]
    assert lo - 1.5 <= pr.head_radius_mm <= hi + 1.5
    lo, hi = PARAM_RANGES["neck_width_mm"]
    assert lo <= g.neck_width_mm <= hi
    # the neck / head-diameter ratio the phantom sampler enforces (0.55-0.8)
    assert 0.55 <= g.neck_width_mm / (2 * pr.head_radius_mm) <= 0.8
    # neck-shaft angle: the phantom spans 123-135 deg; real femurs range wider (about 115-140 deg)
    assert 112.0 <= g.neck_shaft_angle_deg <= 142.0


@pytest.mark.parametrize("scale, angle", [(0.9, None), (1.1, None)] + [(1.0, a) for a in range(0, 360, 45)])
def test_real_femur_takes_a_plausible_head_correction(real, scale, angle):
    """Issue 20 on real anatomy: radius x0.9/x1.1 or the centre 8 px off (the LHDL femur with its pelvis failed
    with "cut off by the image's top, right border" at 8 px): it segments, keeps the circle, and the narrowest
    neck is within 6 % of the automatic width (measured: at most 4.8 %)."""
    pr, auto = real
    (cx, cy), r = auto.head_center_px, auto.head_radius_px
    if angle is None:
        hc = (cx, cy, scale * r)
    else:
        hc = (cx + 8.0 * np.cos(np.radians(angle)), cy + 8.0 * np.sin(np.radians(angle)), r)
    img = DXAImage.from_array(pr.pixels, spacing_mm=pr.spacing_mm, intensity="areal_bmd_g_cm2", scan_type="hip")
    g = segment_femur(img, head_circle=hc)
    assert g, (g.failed_step, g.reason)
    assert g.head_center_px == pytest.approx(hc[:2]) and g.head_radius_px == pytest.approx(hc[2])
    assert abs(g.neck_width_mm / auto.neck_width_mm - 1) < 0.06
