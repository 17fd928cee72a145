"""The lighter path for a head-circle drag: the steps before the head circle are reused by content only.

``segment_femur`` keeps the threshold / femur / side / automatic-head steps
of the last few images (:func:`hipfrac_core.femur.segmentation._cached_prefix`).
A reuse must give exactly what a fresh run gives, and never lend one image's
steps to another image.
"""
import dataclasses

import numpy as np
import pytest
from skimage.draw import polygon2mask

from hipfrac_core.femur import segmentation as seg
from hipfrac_core.femur.rois import polygon_pixels
from hipfrac_core.femur.segmentation import segment_femur
from hipfrac_core.imaging.image import DXAImage
from hipfrac_core.phantoms.hip import make_hip_phantom


def _fresh(*args, **kw):
    seg._PREFIX_CACHE.clear()
    return segment_femur(*args, **kw)


def _same(a, b):
    da, db = a.to_dict(), b.to_dict()
    assert da == db
    for name in ("contour_px", "mask"):
        va, vb = getattr(a, name, None), getattr(b, name, None)
        assert (va is None) == (vb is None)
        if va is not None:
            assert np.array_equal(np.asarray(va), np.asarray(vb))


@pytest.fixture(scope="module")
def phantom():
    return make_hip_phantom(seed=41, side="left")


def test_a_reused_prefix_gives_exactly_the_fresh_result(phantom):
    img = phantom.image
    auto = _fresh(img)
    hc = (auto.head_center_px[0] + 3.0, auto.head_center_px[1] - 2.0, auto.head_radius_px + 1.0)
    fresh = _fresh(img, head_circle=hc)
    segment_femur(img)  # fills the cache
    reused = segment_femur(img, head_circle=hc)
    _same(fresh, reused)
    assert reused.corrections[0].previous == pytest.approx([*auto.head_center_px, auto.head_radius_px])
    _same(segment_femur(img), auto)  # and the automatic run from the cache is the automatic run


def test_another_image_of_the_same_shape_never_gets_the_cached_steps(phantom):
    img = phantom.image
    other = make_hip_phantom(seed=42, side="left").image
    assert other.pixels.shape == img.pixels.shape
    expected = _fresh(other)
    _fresh(img)  # the cache now holds only the first image
    _same(segment_femur(other), expected)
    # one changed pixel is another image too
    px = np.array(img.pixels, float)
    px[5, 5] += 0.5
    changed = dataclasses.replace(img, pixels=px)
    expected = _fresh(changed)
    _fresh(img)
    _same(segment_femur(changed), expected)


def test_failures_are_not_cached_and_keep_the_fields_computed_before_them(phantom):
    img = phantom.image
    wrong = "right"
    first = _fresh(img, side=wrong)
    second = segment_femur(img, side=wrong)
    assert not first and not second and first.failed_step == second.failed_step == "side"
    assert first.reason == second.reason and first.lateral_direction == second.lateral_direction
    assert segment_femur(img)  # the correct side still segments


def test_cached_arrays_are_read_only(phantom):
    segment_femur(phantom.image)
    (pre, _part), = list(seg._PREFIX_CACHE.values())[-1:]
    with pytest.raises(ValueError):
        pre.bone[0, 0] = True


def test_big_images_are_not_kept(monkeypatch, phantom):
    monkeypatch.setattr(seg, "_PREFIX_CACHE_MAX_PIXELS", 100)
    seg._PREFIX_CACHE.clear()
    assert segment_femur(phantom.image)
    assert len(seg._PREFIX_CACHE) == 0


@pytest.mark.parametrize("seed", range(6))
def test_polygon_pixels_is_skimage_polygon2mask_for_float_vertices(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 300))
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    rad = 60 + 25 * np.sin(int(rng.integers(2, 7)) * ang) + rng.uniform(0, 5, n)
    cx, cy = rng.uniform(-30, 310), rng.uniform(-30, 360)  # partly outside the image too
    poly = np.column_stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)])
    assert np.array_equal(polygon_pixels((330, 280), poly), polygon2mask((330, 280), poly[:, ::-1]))


def test_polygon_pixels_counts_centres_on_the_edges_as_inside():
    square = [(2, 2), (8, 2), (8, 8), (2, 8)]
    assert np.array_equal(polygon_pixels((12, 12), square), polygon2mask((12, 12), np.array(square, float)[:, ::-1]))
    # a half-pixel outline, as find_contours gives: same area as the pixels it encloses
    blob = np.zeros((20, 20), bool)
    blob[4:15, 6:12] = True
    outline = [(5.5, 3.5), (11.5, 3.5), (11.5, 14.5), (5.5, 14.5)]
    assert np.array_equal(polygon_pixels(blob.shape, outline), blob)


def test_a_whole_image_outline_and_the_empty_cases():
    assert polygon_pixels((5, 6), [(-1, -1), (10, -1), (10, 10), (-1, 10)]).all()
    assert not polygon_pixels((5, 6), [(20, 20), (30, 20), (30, 30)]).any()
    assert not polygon_pixels((5, 6), [(1, 1.5), (3, 1.5), (2, 1.6)]).any()  # a sliver between centre rows


def test_dxa_image_pixels_are_not_modified(phantom):
    img = DXAImage.from_array(np.array(phantom.image.pixels, float), spacing_mm=phantom.image.spacing_mm)
    before = img.pixels.copy()
    segment_femur(img)
    segment_femur(img, head_circle=(100.0, 100.0, 40.0))
    assert np.array_equal(img.pixels, before)
