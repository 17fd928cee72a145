"""One loader for every DXA image hipfrac reads: DICOM, PNG, TIFF, JPEG and ``.npy``.

:func:`load_image` returns a :class:`~hipfrac_core.imaging.image.DXAImage`
whose pixel spacing (mm) says where it came from (``Provenance.spacing_source``),
whose intensities say what they mean, and whose provenance is
de-identified unless the caller asks for identifiers.

Decisions documented here (and pinned by tests):

* **Spacing** -- a caller's ``spacing_mm`` always wins (``"user"``); else
  Pixel Spacing (0028,0030), else Imager Pixel Spacing (0018,1164), else
  Exposed Area (0040,0303) -- taken as the exposed field's row and column
  extent in mm, divided by Rows and Columns (GE Lunar exports carry only
  this); PNGs written by :mod:`hipfrac_core.phantoms.io` carry their own
  (``"sidecar"``).  Otherwise the caller must give it and the error says so.
  Anything outside 0.05-5 mm is rejected as implausible.
* **Intensity** -- ``"areal_bmd_g_cm2"`` when the DICOM modality LUT
  produces aBMD, which we recognise by Rescale Type (0028,1054) ``"G/CM2"``
  (also ``"GCM2"``, ``"G/CM^2"``, ``"BMD"``), or a hipfrac PNG that says
  so; everything else is ``"relative"`` (larger = more attenuating;
  MONOCHROME1 images are inverted to make that true).
* **Non-square pixels** (tags differing by more than 2 %, at most 4:1) are
  resampled onto square pixels of the finer spacing by linear interpolation
  (recorded in ``details["resampled_from_spacing_mm"]``), unless the caller
  gives ``spacing_mm``.
* **Colour** -- an RGB(A) file whose channels agree to within 2 grey
  levels of 255 (a grey scan saved in colour, as JPEG exports often are)
  is accepted as grey (channel mean).  A vendor's colour export -- a grey
  scan with coloured ROI boxes, lines, text or a legend burned in -- is read
  by inpainting its coloured pixels (:mod:`hipfrac_core.imaging.overlay`);
  the mask of the filled pixels is ``DXAImage.overlay_mask`` and their
  count is in ``details["overlay_pixels"]`` / ``["overlay_fraction"]``.
  White or black annotations cannot be told from the scan by colour and
  stay.  More than 25 % coloured pixels is a colour picture and is
  rejected.  Alpha is ignored.  Multi-frame or 3-D data are rejected.
* **Scan type / side** -- from Protocol Name (0018,1030), Body Part
  Examined, Series/Study Description, Laterality (0020,0060) and Image
  Laterality (0020,0062); a caller's value wins and the source is recorded
  in ``details``.

Examples
--------
>>> import io, numpy as np
>>> buf = io.BytesIO(); np.save(buf, np.ones((40, 50)))
>>> img = load_image(buf.getvalue(), filename="scan.npy", spacing_mm=0.5)
>>> img.shape, img.provenance.format, img.provenance.spacing_source
((40, 50), 'npy', 'user')
>>> load_image(buf.getvalue(), filename="scan.npy")
Traceback (most recent call last):
...
hipfrac_core.errors.ImageError: scan.npy has no pixel spacing in the file; pass spacing_mm= (mm per pixel)
"""
from __future__ import annotations

import hashlib
import io
import math
import os
from pathlib import Path

import numpy as np

from hipfrac_core.imaging.image import SPACING_RANGE_MM, DXAImage, ImageError, Provenance
from hipfrac_core.units import format_size, format_sizes

__all__ = ["load_image", "DEFAULT_MAX_BYTES", "MIN_SIDE_PX", "MAX_SIDE_PX", "MAX_PIXELS", "MAX_INFLATED_BYTES",
           "DICOM_MODALITIES"]

#: Default upload/file size limit in bytes (64 MiB).
DEFAULT_MAX_BYTES = 64 * 1024 * 1024
#: Largest accepted image side and pixel count, checked from the header BEFORE any pixel is
#: decoded (a compressed file of a few hundred kB can decode to gigabytes).  A DXA hip image
#: is under 2000 px a side and a whole-body image under 4000; 6000 px and 24 Mpx (192 MB as
#: float64) leave room for any real export while capping what one image can cost.
MAX_SIDE_PX = 6000
MAX_PIXELS = 24_000_000
#: Largest size a deflate-compressed DICOM may inflate to (checked while inflating, in chunks).
MAX_INFLATED_BYTES = 256 * 1024 * 1024
_DEFLATED_TS = "1.2.840.10008.1.2.1.99"
#: The smallest image side accepted as a DXA scan, in pixels.
MIN_SIDE_PX = 32
#: DICOM modalities DXA exports use (bone densitometry, CR, DX, other).
DICOM_MODALITIES = ("BMD", "CR", "DX", "OT")
_ABMD_RESCALE_TYPES = ("G/CM2", "GCM2", "G/CM^2", "BMD")
_GREY_TOLERANCE = 2.0 / 255.0  # of the full scale: JPEG chroma rounding of a grey image stays within it


# -- reading bytes -------------------------------------------------------------------------
def _read_source(source, filename, max_bytes) -> tuple[bytes, str]:
    if isinstance(source, (bytes, bytearray, memoryview)):
        data = bytes(source)
        name = str(filename) if filename else "uploaded data"
    elif isinstance(source, (str, os.PathLike)):
        p = Path(source)
        if not p.is_file():
            raise ImageError(f"image file {str(p)!r} does not exist or is not a file")
        size = p.stat().st_size
        _check_size(size, p.name, max_bytes)
        data = p.read_bytes()
        name = filename or p.name
    else:
        raise ImageError(
            f"expected a file path or the file's bytes, got {type(source).__name__}"
        )
    _check_size(len(data), name, max_bytes)
    if not data:
        raise ImageError(f"{name} is empty (0 bytes); expected a DICOM, PNG, TIFF, JPEG or .npy image")
    return data, name


def _check_size(size: int, name: str, max_bytes: int | None) -> None:
    if max_bytes is not None and size > max_bytes:
        got, limit = format_sizes(size, max_bytes)
        raise ImageError(f"{name} is {got}, larger than the limit of {limit} for an image file")


def _sniff(data: bytes, name: str) -> str:
    ext = Path(name).suffix.lower()
    if len(data) > 132 and data[128:132] == b"DICM":
        return "dicom"
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        return "png"
    if data.startswith(b"\xff\xd8\xff"):
        return "jpeg"
    if data[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
        return "tiff"
    if data.startswith(b"\x93NUMPY"):
        return "npy"
    if ext in (".dcm", ".dicom", ".ima") or ext == "":
        return "dicom"  # a DICOM dataset without the 128-byte preamble; dcmread decides
    raise ImageError(
        f"{name} is not an image hipfrac can read: expected DICOM, PNG, TIFF, JPEG or .npy, "
        f"got a file of {len(data)} bytes in an unrecognised format"
    )


def _check_pixels(rows, cols, name: str, frames: int = 1) -> None:
    """Refuse an image beyond :data:`MAX_SIDE_PX` / :data:`MAX_PIXELS` from its header, before decoding."""
    rows, cols = int(rows), int(cols)
    if max(rows, cols) > MAX_SIDE_PX or rows * cols * max(int(frames), 1) > MAX_PIXELS:
        raise ImageError(
            f"{name} is {rows} x {cols} pixels; the limit is {MAX_SIDE_PX} pixels a side and "
            f"{MAX_PIXELS / 1e6:.0f} million pixels (a DXA hip scan is under 2000 a side, a whole-body scan "
            "under 4000)")


def _check_inflated_size(data: bytes, name: str) -> None:
    """A deflated DICOM's dataset, inflated in chunks and stopped at :data:`MAX_INFLATED_BYTES`."""
    import zlib

    # the file meta group is not deflated: find where the dataset starts with pydicom's own reader
    from pydicom.filereader import _read_file_meta_info, read_preamble

    fp = io.BytesIO(data)
    read_preamble(fp, force=True)
    _read_file_meta_info(fp)
    d = zlib.decompressobj(-zlib.MAX_WBITS)
    total, pos, chunk = 0, fp.tell(), 1 << 20
    try:
        while pos < len(data):
            # each call returns at most one chunk, so no more than ~1 MiB is ever held
            total += len(d.decompress(data[pos:pos + chunk], chunk))
            while d.unconsumed_tail and total <= MAX_INFLATED_BYTES:
                total += len(d.decompress(d.unconsumed_tail, chunk))
            if total > MAX_INFLATED_BYTES:
                raise ImageError(
                    f"{name} is a deflated DICOM that inflates to more than {format_size(MAX_INFLATED_BYTES)}; "
                    "expected a DXA image (at most a few tens of MiB)")
            pos += chunk
    except zlib.error:
        raise ImageError(f"{name}: the deflated DICOM data cannot be inflated (truncated or corrupt)") from None


def _floats(v) -> list[float]:
    """A DICOM multi-valued number (DS/FD, or a single value) as floats."""
    vals = v if (hasattr(v, "__len__") and not isinstance(v, (str, bytes))) else [v]
    return [float(x) for x in vals]


def _tag(ds, keyword: str, conv, name: str, default=None):
    """A DICOM tag converted by ``conv`` (int, str, _floats); a junk value is refused naming the tag."""
    try:
        v = ds.get(keyword)
    except Exception:  # pydicom converts raw values lazily and raises many types for malformed ones
        v = "<unreadable>"
    if v is None or v == "":
        return default
    try:
        return conv(v)
    except (TypeError, ValueError, OverflowError):
        multi = hasattr(v, "__len__") and not isinstance(v, (str, bytes))
        shown = "\\".join(str(x) for x in v) if multi else str(v)  # DICOM writes multi-values a\b
        raise ImageError(f"{name}: DICOM tag {keyword} has the value '{shown}'; expected "
                         f"{'numbers' if conv is _floats else 'a number' if conv in (int, float) else 'text'}") from None


# -- grey-scale checks ------------------------------------------------------------------------
def _to_grey(arr: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray | None]:
    """A 2-D grey array and the overlay mask (None unless a colour export's overlay was filled).

    (H, W) stays.  (H, W, 2|3|4): alpha is dropped; when the channels agree
    within :data:`_GREY_TOLERANCE` (a grey scan saved in colour) the grey is
    their mean; otherwise the image is read as a vendor's colour export --
    a grey scan with coloured annotations burned in -- whose coloured pixels
    are found and inpainted (:func:`hipfrac_core.imaging.overlay.split_colour_export`).
    More than :data:`~hipfrac_core.imaging.overlay.MAX_IMAGE_OVERLAY_FRACTION`
    of coloured pixels is a colour picture, not a scan, and is refused.
    White or black annotations cannot be told from the scan by colour and
    stay in the pixels.
    """
    from hipfrac_core.imaging import overlay as ov

    a = np.asarray(arr)
    if a.ndim == 2:
        return a, None
    if a.ndim == 3 and a.shape[-1] in (2, 3, 4):
        ch = (a[..., :3] if a.shape[-1] >= 3 else a[..., :1]).astype(np.float64)  # alpha dropped
        if np.issubdtype(a.dtype, np.integer):
            full_scale = float(np.iinfo(a.dtype).max)
        else:
            full_scale = float(ch.max() - ch.min()) or 1.0
        if float(np.abs(ch - ch[..., :1]).max()) <= _GREY_TOLERANCE * full_scale:
            return ch.mean(axis=-1), None
        mask = ov.overlay_mask(ch, full_scale=full_scale)
        frac = float(mask.mean())
        if frac > ov.MAX_IMAGE_OVERLAY_FRACTION:
            raise ImageError(
                f"{name} is a colour image (its red, green and blue channels differ on {100 * frac:.0f} % of "
                f"the pixels); expected a grey-scale DXA scan (coloured annotations on at most "
                f"{100 * ov.MAX_IMAGE_OVERLAY_FRACTION:.0f} % of the pixels are filled in)"
            )
        return ov.fill_overlay(ch.mean(axis=-1), mask), mask
    raise ImageError(
        f"{name} holds an array of shape {a.shape}; expected a single 2-D grey-scale image "
        "(not a 3-D volume, a multi-frame series or a colour image)"
    )


def _overlay_details(mask: np.ndarray | None) -> dict:
    """Provenance facts of a filled overlay (counts only; the mask itself goes on the DXAImage)."""
    if mask is None:
        return {}
    return {"overlay_pixels": int(mask.sum()), "overlay_fraction": float(mask.mean()),
            "overlay_fill": "biharmonic inpainting of the pixels whose colour channels differ"}


# -- formats ------------------------------------------------------------------------------------
def _load_dicom(data: bytes, name: str, include_identifiers: bool):
    import pydicom
    from pydicom.errors import InvalidDicomError

    if _DEFLATED_TS.encode() in data[:1024]:
        _check_inflated_size(data, name)
    try:
        ds = pydicom.dcmread(io.BytesIO(data), force=data[128:132] != b"DICM")
    except (InvalidDicomError, EOFError, OSError, ValueError, KeyError, TypeError) as e:
        raise ImageError(f"{name} is not a readable DICOM file (truncated or corrupt): {type(e).__name__}") from None
    has_magic = data[128:132] == b"DICM"
    if not has_magic and "Rows" not in ds and "PixelData" not in ds:
        raise ImageError(
            f"{name} is not an image hipfrac can read: expected DICOM, PNG, TIFF, JPEG or .npy"
        )
    modality = str(ds.get("Modality", "") or "")
    if modality and modality not in DICOM_MODALITIES:
        raise ImageError(
            f"{name} has DICOM modality {modality!r}; expected a DXA export with modality "
            f"{', '.join(DICOM_MODALITIES)}"
        )
    if not any(t in ds for t in ("PixelData", "FloatPixelData", "DoubleFloatPixelData")):
        # pydicom stops silently at a truncated header, so a file cut before
        # its pixels looks the same as one that never had any: say both.
        raise ImageError(
            f"{name} is a DICOM file without pixel data (7FE0,0010) (a report, or a file truncated "
            "before its pixels); expected a DXA image"
        )
    frames = _tag(ds, "NumberOfFrames", int, name, 1) or 1
    if frames > 1:
        raise ImageError(f"{name} has {frames} frames; expected a single 2-D DXA image")
    rows, cols = _tag(ds, "Rows", int, name), _tag(ds, "Columns", int, name)
    if rows is None or cols is None:
        raise ImageError(f"{name}: the DICOM file has no Rows/Columns; expected a DXA image")
    _check_pixels(rows, cols, name, frames)
    try:
        raw = ds.pixel_array
    except Exception as e:  # pydicom raises many types for short or undecodable data
        raise ImageError(
            f"{name}: the DICOM pixel data cannot be decoded (truncated file or unsupported "
            f"transfer syntax {ds.file_meta.get('TransferSyntaxUID', '?')}): {type(e).__name__}"
        ) from None
    photometric = str(ds.get("PhotometricInterpretation", "MONOCHROME2"))
    if photometric.startswith("MONOCHROME") or raw.ndim == 2:
        grey, overlay = _to_grey(raw, name)
        grey = grey.astype(np.float64)
        from pydicom.pixels import apply_modality_lut

        # junk Rescale Slope/Intercept values are refused naming the tag (never silently ignored)
        for tag in ("RescaleSlope", "RescaleIntercept"):
            v = _tag(ds, tag, float, name)
            if v is not None and not math.isfinite(v):
                raise ImageError(f"{name}: DICOM tag {tag} has the value '{v}'; expected a finite number")
        try:
            grey = np.asarray(apply_modality_lut(grey, ds), dtype=np.float64)
        except (ValueError, TypeError, KeyError, IndexError, AttributeError) as e:
            # pydicom's refusals of a malformed Modality LUT Sequence
            raise ImageError(f"{name}: the DICOM modality LUT cannot be applied ({type(e).__name__}); "
                             "expected Rescale Slope/Intercept or a valid Modality LUT Sequence") from None
        if photometric == "MONOCHROME1":  # larger stored = brighter = less attenuating: flip
            grey = float(grey.max()) + float(grey.min()) - grey
    else:
        grey, overlay = _to_grey(raw, name)
        grey = grey.astype(np.float64)
    rescale_type = str(_tag(ds, "RescaleType", str, name, "") or "").strip().upper()
    intensity = "areal_bmd_g_cm2" if rescale_type in _ABMD_RESCALE_TYPES else "relative"

    spacing = spacing_src = None
    for tag in ("PixelSpacing", "ImagerPixelSpacing"):
        v = _tag(ds, tag, _floats, name)
        if v:
            vals = v if len(v) > 1 else [v[0], v[0]]
            spacing, spacing_src = _isotropic(vals, tag, name), tag
            break
    ea = _tag(ds, "ExposedArea", _floats, name)
    if spacing is None and ea:
        rows, cols = grey.shape
        vals = [ea[0] / rows, ea[1] / cols] if len(ea) >= 2 else [ea[0] / max(rows, cols)] * 2
        spacing, spacing_src = _isotropic(vals, "ExposedArea", name), "ExposedArea"

    text = " ".join(
        str(ds.get(k, "") or "") for k in ("ProtocolName", "BodyPartExamined", "SeriesDescription", "StudyDescription")
    )
    lat = (str(ds.get("ImageLaterality", "") or "") or str(ds.get("Laterality", "") or "")).upper()
    scan_type, side = _scan_from_text(text)
    if lat in ("L", "R"):
        side = "left" if lat == "L" else "right"
    ts = ds.file_meta.get("TransferSyntaxUID", None)
    details = {
        "modality": modality or None,
        "transfer_syntax": getattr(ts, "name", str(ts)) if ts else None,
        "bits_stored": _tag(ds, "BitsStored", int, name, 0) or None,
        "photometric": photometric,
        "rescale_type": rescale_type or None,
        "protocol_name": str(ds.get("ProtocolName", "") or "") or None,
        "manufacturer": str(ds.get("Manufacturer", "") or "") or None,
        # the visit date for a patient's history (the case store); never written into a report
        "acquisition_date": _dicom_date(ds),
        **_overlay_details(overlay),
    }
    identifiers = None
    if include_identifiers:
        identifiers = {
            "patient_name": str(ds.get("PatientName", "") or ""),
            "patient_id": str(ds.get("PatientID", "") or ""),
            "patient_birth_date": str(ds.get("PatientBirthDate", "") or ""),
        }
    return grey, intensity, spacing, spacing_src, scan_type, side, details, identifiers, overlay


def _dicom_date(ds) -> str | None:
    """Acquisition date (ISO YYYY-MM-DD) from Acquisition, Content, Series or Study Date, or None."""
    for tag in ("AcquisitionDate", "ContentDate", "SeriesDate", "StudyDate"):
        v = str(ds.get(tag, "") or "").strip()
        if len(v) == 8 and v.isdigit():
            return f"{v[:4]}-{v[4:6]}-{v[6:]}"
    return None


def _isotropic(vals, tag: str, name: str):
    """Spacing from a tag: a float when the pixels are square (within 2 %), else (row, col) mm."""
    if any((not math.isfinite(v)) or v <= 0 for v in vals):
        raise ImageError(f"{name}: {tag} gives a zero, negative or non-finite pixel spacing {vals} mm; pass spacing_mm=")
    a, b = vals[0], vals[1]
    if abs(a - b) <= 0.02 * max(a, b):
        return 0.5 * (a + b)
    if max(a, b) / min(a, b) > 4.0:
        raise ImageError(
            f"{name}: {tag} gives pixels of {a:g} x {b:g} mm, too anisotropic to resample "
            "(expected square pixels, or at most 4:1); pass spacing_mm= if the tag is wrong"
        )
    return (a, b)


def _resample_square(grey: np.ndarray, row_mm: float, col_mm: float) -> tuple[np.ndarray, float]:
    """Resample non-square pixels onto square ones of the finer spacing (linear interpolation).

    Values are densities per area, so interpolating them keeps their meaning;
    the summed intensity times pixel area is preserved to interpolation accuracy.
    """
    from scipy import ndimage

    s = min(row_mm, col_mm)
    rows = int(round(grey.shape[0] * row_mm / s))
    cols = int(round(grey.shape[1] * col_mm / s))
    out = ndimage.zoom(grey, (rows / grey.shape[0], cols / grey.shape[1]), order=1, mode="nearest", grid_mode=True)
    return out, s


def _scan_from_text(text: str):
    t = text.lower().replace("_", " ")
    scan_type = None
    if any(k in t for k in ("total body", "whole body", "totalbody", "wholebody", "total-body", "whole-body")):
        scan_type = "whole_body"
    elif any(k in t for k in ("femur", "hip", "femoral")):
        scan_type = "hip"
    side = None
    words = t.replace(",", " ").split()
    if "left" in words or t.startswith("l ") or "lt" in words:
        side = "left"
    elif "right" in words or t.startswith("r ") or "rt" in words:
        side = "right"
    return scan_type, side


def _load_raster(data: bytes, fmt: str, name: str):
    from PIL import Image, UnidentifiedImageError

    meta: dict[str, str] = {}
    if fmt == "tiff":
        import tifffile

        try:
            with tifffile.TiffFile(io.BytesIO(data)) as tf:
                if len(tf.pages) > 1:
                    raise ImageError(f"{name} has {len(tf.pages)} pages; expected a single 2-D DXA image")
                shape = tf.pages[0].shape
                _check_pixels(shape[0], shape[1] if len(shape) > 1 else 1, name)
                arr = tf.pages[0].asarray()
        except ImageError:
            raise
        except Exception as e:  # tifffile's refusals of untrusted bytes have no common base (struct, ValueError, ...)
            raise ImageError(f"{name} is not a readable TIFF image (truncated or corrupt): {type(e).__name__}") from None
        bits = int(arr.dtype.itemsize * 8)
    else:
        try:
            pil: Image.Image = Image.open(io.BytesIO(data))  # reads the header only
            _check_pixels(pil.size[1], pil.size[0], name)
            pil.load()
        except Image.DecompressionBombError:
            # PIL's own guard fires at open() beyond ~179 Mpx, before the size is known here
            raise ImageError(f"{name} has more than {MAX_PIXELS / 1e6:.0f} million pixels (the limit is "
                             f"{MAX_SIDE_PX} pixels a side); expected a DXA image") from None
        except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as e:
            raise ImageError(f"{name} is not a readable {fmt.upper()} image (truncated or corrupt): {type(e).__name__}") from None
        n_frames = getattr(pil, "n_frames", 1)
        if n_frames > 1:
            raise ImageError(f"{name} has {n_frames} frames; expected a single 2-D DXA image")
        meta = {k: str(v) for k, v in getattr(pil, "text", {}).items() if k.startswith("hipfrac.")}
        if pil.mode == "P":
            pil = pil.convert("RGBA")
        arr = np.asarray(pil)
        bits = 16 if pil.mode.startswith("I;16") or arr.dtype == np.uint16 else int(arr.dtype.itemsize * 8)
    grey, overlay = _to_grey(arr, name)
    grey = grey.astype(np.float64)
    intensity, spacing, spacing_src, scan_type, side = "relative", None, None, None, None
    if meta:
        try:
            grey = grey * float(meta.get("hipfrac.scale", 1.0)) + float(meta.get("hipfrac.offset", 0.0))
            if "hipfrac.spacing_mm" in meta:
                spacing, spacing_src = float(meta["hipfrac.spacing_mm"]), "sidecar"
        except ValueError:
            raise ImageError(f"{name} has malformed hipfrac metadata text chunks") from None
        if meta.get("hipfrac.intensity") == "areal_bmd_g_cm2":
            intensity = "areal_bmd_g_cm2"
        st = meta.get("hipfrac.scan_type")
        scan_type = st if st in ("hip", "whole_body") else None
        side = meta.get("hipfrac.side") if meta.get("hipfrac.side") in ("left", "right") else None
    details = {"bits": bits, "hipfrac_metadata": bool(meta), **_overlay_details(overlay)}
    return grey, intensity, spacing, spacing_src, scan_type, side, details, None, overlay


def _load_npy(data: bytes, name: str):
    try:
        fp = io.BytesIO(data)
        version = np.lib.format.read_magic(fp)
        read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                       else np.lib.format.read_array_header_2_0)
        shape, _, _ = read_header(fp)
    except (ValueError, EOFError, OSError, SyntaxError) as e:  # numpy's refusals of a malformed header
        raise ImageError(f"{name} is not a readable .npy array (bad header): {type(e).__name__}") from None
    if len(shape) >= 2:
        _check_pixels(shape[0], shape[1], name, int(np.prod(shape[2:])) if len(shape) > 2 else 1)
    try:
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:  # numpy's refusals of a truncated or malformed array
        raise ImageError(f"{name} is not a readable .npy array (truncated or corrupt): {type(e).__name__}") from None
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise ImageError(f"{name} holds dtype {arr.dtype}; expected real numbers")
    grey, overlay = _to_grey(arr, name)
    grey = grey.astype(np.float64)
    return (grey, "relative", None, None, None, None, {"dtype": str(arr.dtype), **_overlay_details(overlay)}, None,
            overlay)


# -- public --------------------------------------------------------------------------------------
def load_image(
    source,
    *,
    spacing_mm: float | None = None,
    scan_type: str | None = None,
    side: str | None = None,
    include_identifiers: bool = False,
    filename: str | None = None,
    max_bytes: int | None = DEFAULT_MAX_BYTES,
    min_side_px: int = MIN_SIDE_PX,
) -> DXAImage:
    """Read a DXA image from a file path or its bytes.

    Parameters
    ----------
    source : str, os.PathLike or bytes
        A path, or the file's bytes (a browser upload).
    spacing_mm : float, optional
        Pixel spacing in mm; overrides the file's (recorded as ``"user"``).
    scan_type : {"hip", "whole_body"}, optional
        Overrides what the file says.
    side : {"left", "right"}, optional
        Overrides what the file says.
    include_identifiers : bool
        Copy patient name / ID / birth date into ``provenance.identifiers``
        (off by default; they are never logged).
    filename : str, optional
        Name for messages and the extension hint when ``source`` is bytes.
    max_bytes : int or None
        Refuse larger inputs (default 64 MiB).
    min_side_px : int
        Refuse images smaller than this on either side (default 32).

    Returns
    -------
    DXAImage
        ``pixels`` float64 of shape (rows, cols); larger = denser.

    Raises
    ------
    ImageError
        With a message naming what was expected and what was found.
    """
    data, name = _read_source(source, filename, max_bytes)
    fmt = _sniff(data, name)
    if fmt == "dicom":
        grey, intensity, sp, sp_src, st, sd, details, ident, overlay = _load_dicom(data, name, include_identifiers)
    elif fmt == "npy":
        grey, intensity, sp, sp_src, st, sd, details, ident, overlay = _load_npy(data, name)
    else:
        grey, intensity, sp, sp_src, st, sd, details, ident, overlay = _load_raster(data, fmt, name)

    if min(grey.shape) < min_side_px:
        raise ImageError(
            f"{name} is {grey.shape[0]} x {grey.shape[1]} pixels, too small for a DXA scan "
            f"(expected at least {min_side_px} pixels a side)"
        )
    if not np.all(np.isfinite(grey)):
        raise ImageError(f"{name} contains NaN or infinite pixel values; expected finite intensities")
    lo, hi = SPACING_RANGE_MM
    if spacing_mm is not None:
        s = spacing_mm
        if not isinstance(s, (int, float, np.floating)) or not math.isfinite(s) or s <= 0:
            raise ImageError(f"spacing_mm must be a positive number of mm per pixel, got {s!r}")
        if not lo <= s <= hi:
            raise ImageError(
                f"spacing_mm = {s!r} mm is implausible for DXA (expected {lo}-{hi} mm per pixel)"
            )
        if sp is not None:
            details = {**details, "file_spacing_mm": sp, "file_spacing_source": sp_src}
        sp, sp_src = float(s), "user"
    elif sp is None:
        raise ImageError(f"{name} has no pixel spacing in the file; pass spacing_mm= (mm per pixel)")
    elif isinstance(sp, tuple):  # non-square pixels from the file: resample to square
        details = {**details, "resampled_from_spacing_mm": [float(sp[0]), float(sp[1])]}
        if overlay is not None:  # any resampled pixel touched by overlay is overlay
            overlay = _resample_square(overlay.astype(np.float64), sp[0], sp[1])[0] > 0.0
        grey, sp = _resample_square(grey, sp[0], sp[1])
    if not lo <= sp <= hi:
        raise ImageError(
            f"{name}: {sp_src} gives a pixel spacing of {sp:g} mm, implausible for DXA "
            f"(expected {lo}-{hi} mm); pass spacing_mm= to override"
        )
    details = dict(details)
    details["scan_type_source"] = "user" if scan_type else ("file" if st else "default")
    if scan_type and st and st != scan_type:
        # kept so the body/femur steps can refuse a swapped pair (a whole-body file given as the hip)
        details["file_scan_type"] = st
    details["side_source"] = "user" if side else ("file" if sd else "default")
    scan = scan_type or st or "unknown"
    sd_final = side or sd
    if scan == "whole_body" and not side:
        sd_final = None  # laterality words in a total-body protocol do not name a femur
    prov = Provenance(
        sha256=hashlib.sha256(data).hexdigest(),
        format=fmt,
        spacing_source=sp_src,
        details=details,
        identifiers=ident,
    )
    return DXAImage(pixels=grey, spacing_mm=sp, intensity=intensity, scan_type=scan, side=sd_final, provenance=prov,
                    overlay_mask=overlay)
