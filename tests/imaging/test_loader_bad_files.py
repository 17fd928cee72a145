"""Every bad-file case of issue 3 gets a clear ImageError (messages pinned)."""
from __future__ import annotations

import io

import numpy as np
import pydicom
import pytest
from PIL import Image

from hipfrac_core.imaging import DXAImage, ImageError, load_image
from hipfrac_core.phantoms.io import dicom_bytes


@pytest.fixture(scope="module")
def good():
    rng = np.random.default_rng(1)
    return DXAImage.from_array(0.5 + rng.random((64, 64)), spacing_mm=0.25, scan_type="hip", side="left")


def _save(ds) -> bytes:
    buf = io.BytesIO()
    ds.save_as(buf)
    return buf.getvalue()


def test_not_an_image_text():
    with pytest.raises(ImageError, match="notes.txt is not an image hipfrac can read: expected DICOM, PNG, TIFF, JPEG"):
        load_image(b"hello, this is a clinical note\n" * 20, filename="notes.txt")


def test_not_an_image_garbage_named_dcm():
    with pytest.raises(ImageError, match="not .*(readable DICOM|an image hipfrac can read)"):
        load_image(bytes(range(256)) * 4, filename="x.dcm")


def test_png_extension_but_garbage_bytes():
    with pytest.raises(ImageError, match="is not an image hipfrac can read"):
        load_image(b"\x00\x01garbage" * 100, filename="scan.png")


def test_empty_file():
    with pytest.raises(ImageError, match="is empty"):
        load_image(b"", filename="e.dcm")


def test_missing_file(tmp_path):
    with pytest.raises(ImageError, match="does not exist"):
        load_image(tmp_path / "nope.dcm")


def test_truncated_dicom(good):
    data = dicom_bytes(good)
    with pytest.raises(ImageError, match="truncated"):
        load_image(data[: len(data) // 2], filename="cut.dcm")


def test_truncated_png(good):
    from hipfrac_core.phantoms.io import png_bytes

    data = png_bytes(good)
    with pytest.raises(ImageError, match="(truncated or corrupt)"):
        load_image(data[: len(data) // 2], filename="cut.png")


def test_dicom_without_pixel_data(good):
    ds = pydicom.dcmread(io.BytesIO(dicom_bytes(good)))
    del ds.PixelData
    with pytest.raises(ImageError, match=r"DICOM file without pixel data \(7FE0,0010\)"):
        load_image(_save(ds), filename="sr.dcm")


def test_non_dxa_modality(good):
    ds = pydicom.dcmread(io.BytesIO(dicom_bytes(good)))
    ds.Modality = "CT"
    with pytest.raises(ImageError, match="modality 'CT'; expected a DXA export with modality BMD, CR, DX, OT"):
        load_image(_save(ds))


def test_multiframe_dicom(good):
    ds = pydicom.dcmread(io.BytesIO(dicom_bytes(good)))
    a = ds.pixel_array
    ds.NumberOfFrames = 2
    ds.PixelData = np.stack([a, a]).tobytes()
    with pytest.raises(ImageError, match="has 2 frames; expected a single 2-D DXA image"):
        load_image(_save(ds))


def test_3d_array():
    buf = io.BytesIO()
    np.save(buf, np.ones((5, 64, 64)))
    with pytest.raises(ImageError, match=r"shape \(5, 64, 64\); expected a single 2-D grey-scale image"):
        load_image(buf.getvalue(), filename="vol.npy", spacing_mm=1.0)


def test_multipage_tiff(tmp_path):
    import tifffile

    p = tmp_path / "stack.tif"
    with tifffile.TiffWriter(p) as tw:
        for _ in range(3):
            tw.write(np.ones((64, 64), dtype=np.uint16), photometric="minisblack")
    with pytest.raises(ImageError, match="stack.tif has 3 pages; expected a single 2-D DXA image"):
        load_image(p, spacing_mm=1.0)


def test_true_colour_png_rejected():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)
    buf = io.BytesIO()
    Image.fromarray(rgb, mode="RGB").save(buf, format="PNG")
    with pytest.raises(ImageError, match="is a colour image .*expected a grey-scale DXA scan"):
        load_image(buf.getvalue(), filename="photo.png", spacing_mm=0.25)


def test_grey_png_saved_as_rgba_accepted():
    a = np.tile(np.arange(64, dtype=np.uint8) * 3, (64, 1))
    buf = io.BytesIO()
    Image.fromarray(a, mode="L").convert("RGBA").save(buf, format="PNG")
    img = load_image(buf.getvalue(), filename="grey.png", spacing_mm=0.25)
    assert np.array_equal(img.pixels, a.astype(float))


def test_too_small():
    buf = io.BytesIO()
    np.save(buf, np.ones((20, 100)))
    with pytest.raises(ImageError, match=r"is 20 x 100 pixels, too small for a DXA scan \(expected at least 32"):
        load_image(buf.getvalue(), filename="tiny.npy", spacing_mm=1.0)


@pytest.mark.parametrize("bad, msg", [
    (0.0, "spacing_mm must be a positive number of mm per pixel, got 0.0"),
    (-0.5, "spacing_mm must be a positive number of mm per pixel, got -0.5"),
    (float("nan"), "spacing_mm must be a positive number"),
    (0.01, r"spacing_mm = 0.01 mm is implausible for DXA \(expected 0.05-5.0 mm per pixel\)"),
    (12.0, r"spacing_mm = 12.0 mm is implausible for DXA"),
])
def test_user_spacing_checked(good, bad, msg):
    with pytest.raises(ImageError, match=msg):
        load_image(dicom_bytes(good), spacing_mm=bad)


@pytest.mark.parametrize("value, msg", [
    ("0", "PixelSpacing gives a zero, negative or non-finite pixel spacing"),
    ("-0.3", "PixelSpacing gives a zero, negative or non-finite pixel spacing"),
    ("9.5", r"PixelSpacing gives a pixel spacing of 9.5 mm, implausible for DXA \(expected 0.05-5.0 mm\); pass spacing_mm="),
])
def test_file_spacing_checked(good, value, msg):
    ds = pydicom.dcmread(io.BytesIO(dicom_bytes(good)))
    ds.PixelSpacing = [value, value]
    with pytest.raises(ImageError, match=msg):
        load_image(_save(ds))


def test_no_spacing_anywhere_says_pass_spacing(good):
    with pytest.raises(ImageError, match="has no pixel spacing in the file; pass spacing_mm="):
        load_image(dicom_bytes(good, spacing_tag=None), filename="nospacing.dcm")
    assert load_image(dicom_bytes(good, spacing_tag=None), spacing_mm=0.25).provenance.spacing_source == "user"


def test_anisotropic_spacing_is_resampled_or_refused(good):
    ds = pydicom.dcmread(io.BytesIO(dicom_bytes(good)))
    ds.PixelSpacing = ["0.25", "0.5"]  # rows 0.25 mm apart, columns 0.5 mm apart
    img = load_image(_save(ds))
    assert img.shape == (64, 128) and img.spacing_mm == pytest.approx(0.25)
    assert img.provenance.details["resampled_from_spacing_mm"] == [0.25, 0.5]
    # integrated intensity x pixel area is kept (a density image stays a density image)
    assert img.pixels.sum() * 0.25**2 == pytest.approx(good.pixels.sum() * 0.25 * 0.5, rel=0.01)
    # the caller's spacing wins: no resampling
    assert load_image(_save(ds), spacing_mm=0.3).shape == (64, 64)
    ds.PixelSpacing = ["0.25", "2.5"]
    with pytest.raises(ImageError, match="too anisotropic to resample"):
        load_image(_save(ds))


def test_size_limit(good):
    data = dicom_bytes(good)
    with pytest.raises(ImageError, match=r"^big\.dcm is \d+ B, larger than the limit of 1000 B for an image file$"):
        load_image(data, filename="big.dcm", max_bytes=1000)
    # binary units, the GUI's too (hipfrac_core.units.format_sizes); no Python parameter name
    with pytest.raises(ImageError, match=r"big\.dcm is 64\.2 MiB, larger than the limit of 64\.0 MiB for an image file$"):
        load_image(bytes(67_300_000), filename="big.dcm")


def test_wrong_source_type():
    with pytest.raises(ImageError, match="expected a file path or the file's bytes, got list"):
        load_image([1, 2, 3])


def _rgb_dicom(good, rgb):
    ds = pydicom.dcmread(io.BytesIO(dicom_bytes(good, bits=8)))
    ds.SamplesPerPixel = 3
    ds.PhotometricInterpretation = "RGB"
    ds.PlanarConfiguration = 0
    ds.PixelData = np.ascontiguousarray(rgb, dtype=np.uint8).tobytes()
    return _save(ds)


def test_colour_dicom_rejected_grey_rgb_dicom_accepted(good):
    rng = np.random.default_rng(3)
    with pytest.raises(ImageError, match="is a colour image"):
        load_image(_rgb_dicom(good, rng.integers(0, 255, (64, 64, 3))), filename="rgb.dcm")
    grey = rng.integers(0, 255, (64, 64))
    img = load_image(_rgb_dicom(good, np.repeat(grey[..., None], 3, axis=2)), filename="grey_rgb.dcm")
    assert img.shape == (64, 64) and np.corrcoef(img.pixels.ravel(), grey.ravel())[0, 1] > 0.999
