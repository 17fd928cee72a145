"""Shared pieces of the issue-12 acceptance catalogue (``test_bad_input_catalogue.py``, ``test_resource_limits.py``).

* :func:`run_hipfrac` runs ``python -m hipfrac_core.cli ...`` (or a Python
  snippet) in a SUBPROCESS and returns its exit code, output, wall-clock time
  and the child's own peak RSS (``os.wait4``), optionally under an address
  space limit (``RLIMIT_AS`` set in ``preexec_fn``).
* :func:`~tests.reliability.cli_in_process.run_hipfrac_in_process` (its own
  module) runs the same command through ``hipfrac_core.cli.main`` in this process.
* :func:`tree_snapshot` records a folder tree's names, types, sizes and
  SHA-256 (symbolic links by their target) so a test can assert that a
  refusal left it byte-for-byte as it was.
* Big-header images are built cheaply, never holding the decoded pixels in
  the test process: :func:`write_zero_png` streams 20000 x 20000 zero rows
  through zlib (388 kB, as in the issue); :func:`write_deflated_dicom`
  streams a 15000 x 15000 PixelData of zeros through raw deflate after a
  pydicom-written header (438 kB for 16-bit).

A plain module (imported by the tests, ``tests/reliability/conftest.py``
holds the fixture): the fixtures are named ``cat_*`` so they cannot clash
with the other reliability tests in this folder.
"""

from __future__ import annotations

import hashlib
import os
import resource
import shutil
import struct
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

HIPFRAC = [sys.executable, "-m", "hipfrac_core.cli"]
PERSON = ["--sex", "female", "--height", "1.6", "--weight", "62"]
GB = 1024**3


# --------------------------------------------------------------------------- running the command
@dataclass
class Run:
    """What one subprocess did."""

    code: int
    stdout: str
    stderr: str
    seconds: float
    maxrss_bytes: int
    argv: list
    cpu_seconds: float = 0.0

    @property
    def stderr_lines(self) -> list[str]:
        return [ln for ln in self.stderr.splitlines() if ln.strip()]

    def describe(self) -> str:
        tail = "\n".join(self.stderr_lines[-6:])
        return (
            f"argv: {self.argv[2:]}\nexit {self.code} after {self.seconds:.2f} s ({self.cpu_seconds:.2f} s CPU), peak RSS "
            f"{self.maxrss_bytes / 2**20:.0f} MB\n--- stdout (start) ---\n{self.stdout[:1500]}\n"
            f"--- stderr (end) ---\n{tail}"
        )


def _env(extra: dict | None) -> dict:
    env = dict(os.environ)
    # one BLAS thread per child: the machine has two cores shared with other work
    env.update(
        {
            "OMP_NUM_THREADS": "1",
            "OPENBLAS_NUM_THREADS": "1",
            "MKL_NUM_THREADS": "1",
            "MPLBACKEND": "Agg",
            "PYTHONWARNINGS": "ignore",
            "PYTHONDONTWRITEBYTECODE": "1",
        }
    )
    env.update(extra or {})
    return env


def run_hipfrac(
    args,
    *,
    cwd,
    python_code: str | None = None,
    env: dict | None = None,
    timeout: float = 120.0,
    rlimit_as_bytes: int | None = None,
) -> Run:
    """Run ``hipfrac ARGS`` (or ``python -c python_code ARGS``) as a child process in ``cwd``.

    stdout/stderr go to anonymous temporary files (not into ``cwd``, whose tree
    the tests snapshot).  The child is reaped with ``os.wait4`` so
    ``maxrss_bytes`` is that child's own peak resident set, not the largest of
    every child this test process ever had.  On timeout the child is killed
    (by its pid) and the returned code is -9.
    """
    argv = ([sys.executable, "-c", python_code] if python_code is not None else list(HIPFRAC)) + [str(a) for a in args]

    def limit():  # runs in the child before exec
        if rlimit_as_bytes is not None:
            resource.setrlimit(resource.RLIMIT_AS, (rlimit_as_bytes, rlimit_as_bytes))

    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        t0 = time.monotonic()
        proc = subprocess.Popen(
            argv,
            cwd=str(cwd),
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=err,
            env=_env(env),
            preexec_fn=limit if rlimit_as_bytes is not None else None,
        )
        reaped = threading.Event()

        def kill():  # by its pid, and only while it has not been reaped
            if not reaped.is_set():
                proc.kill()

        killer = threading.Timer(timeout, kill)
        killer.start()
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        finally:
            reaped.set()
            killer.cancel()
        seconds = time.monotonic() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here; keep Popen from waiting again
        out.seek(0)
        err.seek(0)
        return Run(
            proc.returncode,
            out.read().decode("utf-8", "replace"),
            err.read().decode("utf-8", "replace"),
            seconds,
            int(usage.ru_maxrss) * 1024,
            argv,  # ru_maxrss is in kB on Linux
            float(usage.ru_utime + usage.ru_stime),
        )


# --------------------------------------------------------------------------- folder snapshots
def tree_snapshot(root) -> dict:
    """``{relative path: (kind, size, sha256 | link target)}`` of everything under ``root`` (links not followed).

    ``root`` itself is recorded as ``"."`` (absent, a link, a file or a folder).
    """
    root = Path(root)
    snap: dict = {}

    def entry(p: Path):
        if p.is_symlink():
            return ("link", 0, os.readlink(p))
        if p.is_dir():
            return ("dir", 0, "")
        if p.is_file():
            data = p.read_bytes()
            return ("file", len(data), hashlib.sha256(data).hexdigest())
        return ("other", 0, "")

    if not root.exists() and not root.is_symlink():
        return {".": ("absent", 0, "")}
    snap["."] = entry(root)
    if snap["."][0] != "dir":
        return snap
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            snap[str(p.relative_to(root))] = entry(p)
    return snap


def snapshot_diff(before: dict, after: dict) -> list[str]:
    """Human-readable differences between two :func:`tree_snapshot` results."""
    lines = []
    for k in sorted(set(before) | set(after)):
        if k not in before:
            lines.append(f"new: {k} {after[k][:2]}")
        elif k not in after:
            lines.append(f"gone: {k}")
        elif before[k] != after[k]:
            lines.append(f"changed: {k} {before[k][:2]} -> {after[k][:2]}")
    return lines


# --------------------------------------------------------------------------- big-header images, built cheaply
def _png_chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)


def write_zero_png(path, width: int, height: int) -> Path:
    """An 8-bit grey PNG of zeros, its IDAT streamed through zlib a few rows at a time (no big buffer)."""
    comp = zlib.compressobj(9)
    row = b"\x00" * (width + 1)  # filter byte 0 + the row
    per = max(1, (4 << 20) // len(row))
    block = row * per
    parts, left = [], height
    while left:
        n = min(per, left)
        parts.append(comp.compress(block if n == per else row * n))
        left -= n
    parts.append(comp.flush())
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    path = Path(path)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n"
        + _png_chunk(b"IHDR", ihdr)
        + _png_chunk(b"IDAT", b"".join(parts))
        + _png_chunk(b"IEND", b"")
    )
    return path


def write_deflated_dicom(path, rows: int, cols: int, bits: int = 16, spacing_mm: float = 0.5) -> Path:
    """A Deflated Explicit VR Little Endian DICOM of zeros: header by pydicom, PixelData streamed into deflate."""
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.filebase import DicomBytesIO
    from pydicom.filewriter import write_dataset, write_file_meta_info
    from pydicom.uid import SecondaryCaptureImageStorage, generate_uid

    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = SecondaryCaptureImageStorage
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = "1.2.840.10008.1.2.1.99"  # Deflated Explicit VR Little Endian
    ds = Dataset()
    ds.SOPClassUID = SecondaryCaptureImageStorage
    ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
    ds.Modality = "OT"
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = "MONOCHROME2"
    ds.Rows, ds.Columns = rows, cols
    ds.BitsAllocated = ds.BitsStored = bits
    ds.HighBit = bits - 1
    ds.PixelRepresentation = 0
    ds.PixelSpacing = [spacing_mm, spacing_mm]
    body = DicomBytesIO()
    body.is_little_endian, body.is_implicit_VR = True, False
    write_dataset(body, ds)
    nbytes = rows * cols * bits // 8
    head = (
        body.getvalue()
        + struct.pack("<HH", 0x7FE0, 0x0010)
        + (b"OW" if bits == 16 else b"OB")
        + b"\0\0"
        + struct.pack("<I", nbytes)
    )
    # level 1, not 9: the same zeros in a 2 MB stream instead of 0.46 MB (both far below any file-size limit),
    # deflated in a quarter of the CPU time and inflated by the command under test in half (the refusal
    # happens while inflating, so what is checked is the same)
    comp = zlib.compressobj(1, zlib.DEFLATED, -zlib.MAX_WBITS)
    parts = [comp.compress(head)]
    block = b"\0" * (4 << 20)
    left = nbytes
    while left:
        n = min(len(block), left)
        parts.append(comp.compress(block if n == len(block) else block[:n]))
        left -= n
    parts.append(comp.flush())
    fm = DicomBytesIO()
    fm.is_little_endian, fm.is_implicit_VR = True, False
    write_file_meta_info(fm, meta, enforce_standard=True)
    path = Path(path)
    path.write_bytes(b"\0" * 128 + b"DICM" + fm.getvalue() + b"".join(parts))
    return path


def junk_dicom_tag(src: bytes, keyword: str, junk: str) -> bytes:
    """``src`` (a DICOM file) with the text tag ``keyword`` set to the raw value ``junk`` (e.g. ``abc\\def``).

    pydicom refuses to write a junk DS/IS, so a valid placeholder of the same
    length is written and then replaced byte for byte.
    """
    import io
    import random

    import pydicom

    rng = random.Random(0)
    for _ in range(200):
        ds = pydicom.dcmread(io.BytesIO(src))
        ph = "".join("\\" if c == "\\" else rng.choice("123456789") for c in junk)
        setattr(ds, keyword, ph.split("\\") if "\\" in ph else ph)
        buf = io.BytesIO()
        ds.save_as(buf)
        data = buf.getvalue()

        def pad(s):
            return (s + " " * (len(s) % 2)).encode("ascii")

        if data.count(pad(ph)) == 1:
            return data.replace(pad(ph), pad(junk))
    raise AssertionError(f"no unique placeholder for {keyword}")


# --------------------------------------------------------------------------- session inputs
class CatalogueInputs:
    """Good and big images the cases copy from, each built on first use (once per test process).

    ``hip`` (calibrated hip phantom DICOM, seed 2), ``hip_plain_png`` (the same
    without spacing), ``wb`` (whole-body phantom DICOM, 4 mm), ``small`` (64 x 64
    DICOM for the bad-file cases), ``big_png`` (20000 x 20000 zeros, ~389 kB),
    ``deflated16`` (15000 x 15000 16-bit deflated DICOM: inflates to 450 MB),
    ``deflated8`` (15000 x 15000 8-bit: 225 MB, under the inflate cap, refused
    by its Rows/Columns).
    """

    def __init__(self, folder: Path):
        self.dir = Path(folder)
        self._paths: dict[str, Path] = {}
        self._lock = threading.Lock()

    def _build(self, key: str) -> Path:
        d = self.dir
        if key in ("hip", "hip_plain_png"):
            from hipfrac_core.phantoms.hip import make_hip_phantom
            from hipfrac_core.phantoms.io import write_dicom, write_png

            hip = make_hip_phantom(seed=2, side="left").image
            return Path(
                write_dicom(hip, d / "hip.dcm") if key == "hip" else write_png(hip, d / "hip_plain.png", metadata=False)
            )
        if key == "wb":
            from hipfrac_core.phantoms.io import write_dicom
            from hipfrac_core.phantoms.whole_body import make_whole_body_phantom

            wb = make_whole_body_phantom(sex="female", height_m=1.6, mass_kg=62.0, seed=0, spacing_mm=4.0).image
            return Path(write_dicom(wb, d / "wb.dcm"))
        if key == "small":
            import numpy as np

            from hipfrac_core.imaging.image import DXAImage
            from hipfrac_core.phantoms.io import dicom_bytes

            rng = np.random.default_rng(1)
            small = DXAImage.from_array(0.5 + rng.random((64, 64)), spacing_mm=0.25, scan_type="hip", side="left")
            (d / "small.dcm").write_bytes(dicom_bytes(small))
            return d / "small.dcm"
        if key == "big_png":
            return write_zero_png(d / "big.png", 20000, 20000)
        if key == "deflated16":
            return write_deflated_dicom(d / "deflated16.dcm", 15000, 15000, bits=16)
        if key == "deflated8":
            return write_deflated_dicom(d / "deflated8.dcm", 15000, 15000, bits=8)
        raise KeyError(key)

    def __getitem__(self, key: str) -> Path:
        with self._lock:
            if key not in self._paths:
                self._paths[key] = self._build(key)
            return self._paths[key]


def copy_input(inputs: CatalogueInputs, key: str, dest_dir: Path, name: str | None = None) -> str:
    """Copy ``inputs[key]`` into ``dest_dir`` (as ``name``) and return the file name (for argv relative to cwd)."""
    src = inputs[key]
    name = name or src.name
    shutil.copyfile(src, dest_dir / name)
    return name
