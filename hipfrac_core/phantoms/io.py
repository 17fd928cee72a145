"""Writing phantom images and their ground truth: DICOM, PNG and JSON, all atomic.

DICOM files follow what clinical DXA exports look like (modality ``BMD``,
``CR`` or ``OT``; scan type in Protocol Name (0018,1030), e.g. ``"Left
Femur"``, ``"Total Body"``) so the loader is exercised on the same tags it
meets in the clinic.

Calibration convention (read back by :func:`hipfrac_core.imaging.load_image`):
stored values ``S`` map to the image's values by the DICOM modality LUT
``v = RescaleSlope * S + RescaleIntercept``; when the image is calibrated
areal BMD, Rescale Type (0028,1054) is ``"G/CM2"`` and ``v`` is in g/cm^2.
Any other Rescale Type (we write ``"US"``, unspecified) means relative
attenuation.

PNG files carry text chunks ``hipfrac.spacing_mm``, ``hipfrac.intensity``,
``hipfrac.scale`` and ``hipfrac.offset`` (``v = scale * stored + offset``),
so a PNG written here is self-describing; PNGs from elsewhere need the
caller's spacing.
"""
from __future__ import annotations

import datetime as _dt
import io
import json
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from hipfrac_core.imaging.image import DXAImage
from hipfrac_core.io_utils import atomic_write_bytes, atomic_write_text

__all__ = [
    "write_dicom",
    "dicom_bytes",
    "write_png",
    "png_bytes",
    "write_truth_json",
    "protocol_name_for",
    "ABMD_RESCALE_TYPES",
]

#: Rescale Type values that mean "the rescaled values are areal BMD in g/cm^2".
ABMD_RESCALE_TYPES = ("G/CM2", "GCM2", "G/CM^2", "BMD")

_SOP_CLASS = {
    "CR": "1.2.840.10008.5.1.4.1.1.1",  # Computed Radiography Image Storage
    "DX": "1.2.840.10008.5.1.4.1.1.1.1",  # Digital X-Ray Image Storage - For Presentation
}
_SECONDARY_CAPTURE = "1.2.840.10008.5.1.4.1.1.7"


def protocol_name_for(scan_type: str, side: str | None) -> str:
    """The GE-Lunar-style Protocol Name for a scan type and side.

    >>> protocol_name_for("hip", "left"), protocol_name_for("whole_body", None)
    ('Left Femur', 'Total Body')
    """
    if scan_type == "whole_body":
        return "Total Body"
    if scan_type == "hip":
        return f"{(side or 'left').capitalize()} Femur"
    return "Unknown"


def _quantise(values: np.ndarray, bits: int) -> tuple[np.ndarray, float, float]:
    """Map float values to unsigned integers: ``v ~= slope * stored + intercept``."""
    v = np.asarray(values, dtype=np.float64)
    lo = min(0.0, float(v.min()))
    hi = float(v.max())
    top = 2**bits - 1
    slope = (hi - lo) / top if hi > lo else 1.0
    stored = np.clip(np.rint((v - lo) / slope), 0, top)
    dtype = np.uint8 if bits == 8 else np.uint16
    return stored.astype(dtype), slope, lo


def dicom_bytes(
    image: DXAImage,
    *,
    modality: str = "BMD",
    protocol_name: str | None = None,
    patient_name: str = "PHANTOM^DEMO",
    patient_id: str = "PHANTOM-0001",
    patient_birth_date: str = "",
    rescale_to_abmd: bool | None = None,
    spacing_tag: str | None = "PixelSpacing",
    transfer_syntax: str = "explicit",
    bits: int = 16,
    manufacturer: str = "hipfrac phantom",
    body_part: str | None = None,
    laterality: str | None = None,
    uid_entropy: str | None = None,
    date: str | None = None,
) -> bytes:
    """Encode a :class:`DXAImage` as a DICOM Part-10 file and return its bytes.

    Parameters
    ----------
    image : DXAImage
    modality : {"BMD", "CR", "DX", "OT"}
    protocol_name : str, optional
        Default from the scan type and side (:func:`protocol_name_for`).
    patient_name, patient_id, patient_birth_date : str
        Identifiers (phantoms get obviously fake ones).
    rescale_to_abmd : bool, optional
        Write Rescale Type ``"G/CM2"`` (values are aBMD).  Default: whether
        ``image.intensity == "areal_bmd_g_cm2"``.
    spacing_tag : {"PixelSpacing", "ImagerPixelSpacing", "ExposedArea", None}
        Where the spacing goes; ``"ExposedArea"`` mimics GE Lunar exports
        (Exposed Area (0040,0303) = rows x columns extent in mm, rounded to
        whole mm as the tag is US); ``None`` writes no spacing at all.
    transfer_syntax : {"explicit", "implicit", "rle", "jpeg_baseline"}
        ``"rle"`` is RLE Lossless (pydicom encodes it natively);
        ``"jpeg_baseline"`` is lossy 8-bit JPEG (Pillow encodes it).
    bits : {8, 16}
        Bits stored (``jpeg_baseline`` forces 8).
    uid_entropy : str, optional
        Derive the UIDs from this string (deterministic files); random otherwise.
    date : str, optional
        Study/content date ``YYYYMMDD``; today by default.
    """
    import pydicom
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import (
        UID,
        ExplicitVRLittleEndian,
        ImplicitVRLittleEndian,
        JPEGBaseline8Bit,
        RLELossless,
        generate_uid,
    )

    if modality not in ("BMD", "CR", "DX", "OT"):
        raise ValueError(f"modality must be one of BMD, CR, DX, OT, got {modality!r}")
    if transfer_syntax == "jpeg_baseline":
        bits = 8
    if bits not in (8, 16):
        raise ValueError(f"bits must be 8 or 16, got {bits!r}")
    if rescale_to_abmd is None:
        rescale_to_abmd = image.intensity == "areal_bmd_g_cm2"
    stored, slope, intercept = _quantise(image.pixels, bits)
    rows, cols = stored.shape

    sop_class = UID(_SOP_CLASS.get(modality, _SECONDARY_CAPTURE))
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = sop_class
    def uid(part: str):
        return generate_uid(entropy_srcs=[uid_entropy, part]) if uid_entropy else generate_uid()

    meta.MediaStorageSOPInstanceUID = uid("sop")
    meta.TransferSyntaxUID = ImplicitVRLittleEndian if transfer_syntax == "implicit" else ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID = sop_class
    ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
    ds.StudyInstanceUID = uid("study")
    ds.SeriesInstanceUID = uid("series")
    today = date or _dt.date.today().strftime("%Y%m%d")
    ds.StudyDate = ds.ContentDate = today
    ds.Modality = modality
    ds.Manufacturer = manufacturer
    ds.PatientName = patient_name
    ds.PatientID = patient_id
    ds.PatientBirthDate = patient_birth_date
    ds.ProtocolName = protocol_name or protocol_name_for(image.scan_type, image.side)
    if body_part:
        ds.BodyPartExamined = body_part
    if laterality:
        ds.Laterality = laterality
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = "MONOCHROME2"
    ds.Rows, ds.Columns = rows, cols
    ds.BitsAllocated = bits
    ds.BitsStored = bits
    ds.HighBit = bits - 1
    ds.PixelRepresentation = 0
    ds.RescaleSlope = f"{slope:.10g}"
    ds.RescaleIntercept = f"{intercept:.10g}"
    ds.RescaleType = "G/CM2" if rescale_to_abmd else "US"
    sp = f"{image.spacing_mm:.6g}"
    if spacing_tag == "PixelSpacing":
        ds.PixelSpacing = [sp, sp]
    elif spacing_tag == "ImagerPixelSpacing":
        ds.ImagerPixelSpacing = [sp, sp]
    elif spacing_tag == "ExposedArea":
        ds.ExposedArea = [int(round(rows * image.spacing_mm)), int(round(cols * image.spacing_mm))]
    elif spacing_tag is not None:
        raise ValueError(
            f"spacing_tag must be PixelSpacing, ImagerPixelSpacing, ExposedArea or None, got {spacing_tag!r}"
        )
    ds.PixelData = stored.tobytes()

    if transfer_syntax == "rle":
        ds.compress(RLELossless)
    elif transfer_syntax == "jpeg_baseline":
        from PIL import Image
        from pydicom.encaps import encapsulate

        buf = io.BytesIO()
        Image.fromarray(stored, mode="L").save(buf, format="JPEG", quality=95)
        ds.PixelData = encapsulate([buf.getvalue()])
        ds["PixelData"].VR = "OB"
        ds.file_meta.TransferSyntaxUID = JPEGBaseline8Bit
        ds.LossyImageCompression = "01"
    elif transfer_syntax not in ("explicit", "implicit"):
        raise ValueError(
            f"transfer_syntax must be explicit, implicit, rle or jpeg_baseline, got {transfer_syntax!r}"
        )
    out = io.BytesIO()
    pydicom.dcmwrite(out, ds, enforce_file_format=True)
    return out.getvalue()


def write_dicom(image: DXAImage, path, **kw) -> Path:
    """Write ``image`` as a DICOM file atomically; keywords as :func:`dicom_bytes`.

    Returns the path written.
    """
    return atomic_write_bytes(path, dicom_bytes(image, **kw))


def png_bytes(image: DXAImage, *, bits: int = 16, metadata: bool = True) -> bytes:
    """Encode ``image`` as a grey PNG (8 or 16 bit), scaled to the full range.

    With ``metadata=True`` the spacing, intensity kind and the linear map
    back to the image's values go into text chunks (see module docstring).
    """
    from PIL import Image
    from PIL.PngImagePlugin import PngInfo

    if bits not in (8, 16):
        raise ValueError(f"bits must be 8 or 16, got {bits!r}")
    stored, slope, intercept = _quantise(image.pixels, bits)
    pil = Image.fromarray(stored, mode="L") if bits == 8 else Image.fromarray(stored.astype(np.uint16))
    info = PngInfo()
    if metadata:
        info.add_text("hipfrac.spacing_mm", f"{image.spacing_mm:.9g}")
        info.add_text("hipfrac.intensity", image.intensity)
        info.add_text("hipfrac.scale", f"{slope:.12g}")
        info.add_text("hipfrac.offset", f"{intercept:.12g}")
        info.add_text("hipfrac.scan_type", image.scan_type)
        if image.side:
            info.add_text("hipfrac.side", image.side)
    buf = io.BytesIO()
    pil.save(buf, format="PNG", pnginfo=info)
    return buf.getvalue()


def write_png(image: DXAImage, path, *, bits: int = 16, metadata: bool = True) -> Path:
    """Write ``image`` as a PNG atomically (see :func:`png_bytes`); returns the path."""
    return atomic_write_bytes(path, png_bytes(image, bits=bits, metadata=metadata))


def _jsonable(obj: Any) -> Any:
    from hipfrac_core.io_utils import to_jsonable

    return to_jsonable(obj)


def write_truth_json(truth: Mapping[str, Any], path) -> Path:
    """Write a phantom's ground truth as indented JSON, atomically.

    Arrays become nested lists; large boolean masks should be left out of
    ``truth`` by the caller (they belong in the image, not the JSON).

    >>> import tempfile, os
    >>> p = write_truth_json({"mass_kg": np.float64(1.5)}, os.path.join(tempfile.mkdtemp(), "t.json"))
    >>> json.loads(p.read_text())
    {'mass_kg': 1.5}
    """
    return atomic_write_text(path, json.dumps(_jsonable(dict(truth)), indent=2) + "\n")
