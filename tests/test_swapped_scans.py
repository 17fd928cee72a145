"""A hip and a whole-body image given the wrong way round are refused with a reason, not mis-analysed.

The loader lets the caller's scan type override the file's, so the file's own
(Protocol Name) scan type is kept in the provenance and checked downstream.
"""
from hipfrac_core.body.from_dxa import body_from_whole_body
from hipfrac_core.femur.segmentation import segment_femur
from hipfrac_core.imaging import load_image
from hipfrac_core.phantoms.hip import make_hip_phantom
from hipfrac_core.phantoms.io import dicom_bytes
from hipfrac_core.phantoms.whole_body import make_whole_body_phantom


def test_hip_file_loaded_as_whole_body_is_refused():
    hip = make_hip_phantom(seed=0, spacing_mm=0.5).image
    img = load_image(dicom_bytes(hip, protocol_name="Left Femur"), scan_type="whole_body")
    assert img.scan_type == "whole_body" and img.provenance.details["file_scan_type"] == "hip"
    est = body_from_whole_body(img, sex="female", height_m=1.6, mass_kg=62.0)
    assert not est and "the file says it is a hip scan" in est.reason and "swapped" in est.reason


def test_whole_body_file_loaded_as_hip_is_refused():
    wb = make_whole_body_phantom(sex="female", height_m=1.6, mass_kg=62.0, seed=0, spacing_mm=4.0).image
    img = load_image(dicom_bytes(wb, protocol_name="Total Body"), scan_type="hip")
    g = segment_femur(img)
    assert not g and g.failed_step == "input" and "whole-body scan" in g.reason and "swapped" in g.reason


def test_agreeing_or_unstated_scan_type_is_not_flagged():
    hip = make_hip_phantom(seed=0, spacing_mm=0.5).image
    for proto in ("Left Femur", "Study"):
        img = load_image(dicom_bytes(hip, protocol_name=proto), scan_type="hip")
        assert "file_scan_type" not in img.provenance.details
        assert segment_femur(img)


def test_swapped_images_on_the_command_line(tmp_path, capsys):
    """``fall --whole-body HIP`` falls back to de Leva and says why; ``segment WB`` fails at its input step."""
    import json

    from hipfrac_core.cli import main
    from hipfrac_core.phantoms.io import write_dicom

    hip = write_dicom(make_hip_phantom(seed=0, spacing_mm=0.5).image, tmp_path / "hip.dcm")
    wb = write_dicom(make_whole_body_phantom(sex="female", height_m=1.6, mass_kg=62.0, seed=0, spacing_mm=4.0).image,
                     tmp_path / "wb.dcm")
    rc = main(["fall", "--whole-body", str(hip), "--sex", "female", "--height", "1.6", "--weight", "62", "--json"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["route"] == "de_leva_fallback"
    assert any("could not be used" in w and "hip" in w for w in d["warnings"])
    rc = main(["segment", str(wb), "--json"])
    g = json.loads(capsys.readouterr().out)
    assert rc == 1 and g["ok"] is False and g["failed_step"] == "input" and "whole-body" in g["reason"]


def test_assess_with_swapped_images_is_refused_before_computing_and_keeps_the_earlier_report(tmp_path, capsys):
    """``assess --hip WB --whole-body HIP`` (headers say so): exit 2, one line, the earlier report untouched (issue 21)."""
    from hipfrac_core.cli import main
    from hipfrac_core.phantoms.io import write_dicom

    hip = write_dicom(make_hip_phantom(seed=0, spacing_mm=0.5).image, tmp_path / "hip.dcm", protocol_name="Left Femur")
    wb = write_dicom(make_whole_body_phantom(sex="female", height_m=1.6, mass_kg=62.0, seed=0, spacing_mm=4.0).image,
                     tmp_path / "wb.dcm", protocol_name="Total Body")
    person = ["--sex", "female", "--height", "1.6", "--weight", "62", "--age", "68"]
    out = tmp_path / "out"
    assert main(["assess", "--hip", str(hip), "--whole-body", str(wb), *person, "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    capsys.readouterr()
    rc = main(["assess", "--hip", str(wb), "--whole-body", str(hip), *person, "--out", str(out), "--replace"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "swapped" in err[0] and "DICOM header" in err[0], err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
