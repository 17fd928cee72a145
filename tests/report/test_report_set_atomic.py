"""The three report files are published as one set: all together or not at all, whatever kills the writer.

Patient A's set is put into a folder first; patient B's ``hipfrac assess`` is
then killed (SIGKILL) into that folder at each step of publishing, timed by
polling the parent folder for the staging folder and its files, and the
output folder must hold A's complete set or B's, never a mix, never a
temporary file.  The unit tests cover the refusals, the reader of a set
(mixed, incomplete), the rename fallback and the clean-up of crash leftovers.
"""
import errno
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

import hipfrac_core.report as report
import hipfrac_core.report.publish as publish
from hipfrac_core.assessment import Patient, assess
from hipfrac_core.demo import demo_patient
from hipfrac_core.errors import OutputError
from hipfrac_core.report.publish import is_staging_name

NAMES = sorted(report.REPORT_FILES.values())
# patient B: another hip (a phantom) and other body parameters; the same on the command line and in-process
B_PARAMS = {"sex": "male", "height_m": 1.78, "mass_kg": 83.0}


@pytest.fixture(scope="module")
def b_hip(tmp_path_factory):
    from hipfrac_core.phantoms.hip import make_hip_phantom
    from hipfrac_core.phantoms.io import write_dicom

    return write_dicom(make_hip_phantom(side="left", seed=3).image, tmp_path_factory.mktemp("b") / "hip_b.dcm")


@pytest.fixture(scope="module")
def a_set(tmp_path_factory):
    """Folder holding patient A's (the demo's) complete report set, and A's case hash."""
    a = assess(demo_patient())
    folder = tmp_path_factory.mktemp("a") / "set"
    report.write_report(a, folder)
    return folder, a.case_hash


@pytest.fixture(scope="module")
def b_assessment(b_hip):
    return assess(Patient(hip=str(b_hip), **B_PARAMS))


@pytest.fixture(scope="module")
def b_set(b_assessment, tmp_path_factory):
    folder = tmp_path_factory.mktemp("bset") / "set"
    report.write_report(b_assessment, folder)
    return folder


def _copy_set(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _staging(parent: Path) -> list[str]:
    return sorted(e.name for e in os.scandir(parent) if is_staging_name(e.name))


def _assert_complete_set(out: Path, allowed_hashes) -> str:
    """The folder holds exactly one complete, consistent report set; returns its case hash."""
    assert sorted(os.listdir(out)) == NAMES  # no temp file, nothing missing
    rep = report.read_report_set(out)  # sibling SHA-256 and the PDF/HTML case hashes agree with the JSON
    assert rep["case_hash"] in allowed_hashes
    return rep["case_hash"]


# --- the CLI killed at every step of publishing ------------------------------------------------------------

def _cli(b_hip: Path, out: Path) -> list[str]:
    script = Path(sys.executable).with_name("hipfrac")
    head = [str(script)] if script.exists() else [sys.executable, "-c",
                                                   "import sys; from hipfrac_core.cli import main; sys.exit(main())"]
    return head + ["assess", "--hip", str(b_hip), "--sex", B_PARAMS["sex"], "--height", str(B_PARAMS["height_m"]),
                   "--weight", str(B_PARAMS["mass_kg"]), "--out", str(out), "--replace"]


def _staged_count(parent: Path, pid: int) -> int:
    """Files in the staging folder of process ``pid`` in ``parent``; -1 without one."""
    best = -1
    for name in _staging(parent):
        if name.rsplit("-", 2)[1] != str(pid):
            continue  # left behind by an earlier, killed run
        try:
            best = max(best, len(os.listdir(parent / name)))
        except FileNotFoundError:  # renamed or removed between the two looks
            pass
    return best


def _replaced(out: Path, ino: int) -> bool:
    try:
        return os.stat(out).st_ino != ino
    except FileNotFoundError:  # only the rename fallback has a moment without the folder
        return True


# when to kill: a predicate over (parent, out, inode of the earlier out folder, pid), checked in a tight loop
KILL_POINTS = {
    "staging folder created": lambda parent, out, ino, pid: _staged_count(parent, pid) >= 0,
    "first file staged": lambda parent, out, ino, pid: _staged_count(parent, pid) >= 1,
    "second file staged": lambda parent, out, ino, pid: _staged_count(parent, pid) >= 2,
    "all staged": lambda parent, out, ino, pid: _staged_count(parent, pid) >= 3,
    "right after exchange": lambda parent, out, ino, pid: _replaced(out, ino),
}
# where the set must be after these kills (for the others it depends on how fast the kill lands)
EXPECTED = {"staging folder created": "A", "right after exchange": "B"}


def _wait_for_a_creation(parent: Path, proc) -> None:
    """Block until something is created in ``parent`` or ``proc`` ends (Linux inotify + pidfd; no sleeping).

    The child computes for seconds before it publishes; spinning all that time
    would take a core from it on a small machine.  Without inotify: return at once.
    """
    import ctypes
    import select

    libc = ctypes.CDLL(None, use_errno=True)
    if not hasattr(libc, "inotify_init1") or not hasattr(os, "pidfd_open"):
        return
    ifd = libc.inotify_init1(os.O_CLOEXEC)
    if ifd < 0:
        return
    try:
        if libc.inotify_add_watch(ifd, os.fsencode(parent), 0x100) < 0:  # IN_CREATE
            return
        pfd = os.pidfd_open(proc.pid)
        try:
            if proc.poll() is None and not _staging(parent):  # it may have started before the watch
                select.select([ifd, pfd], [], [])
        finally:
            os.close(pfd)
    finally:
        os.close(ifd)


def _run_and_kill(cmd, parent: Path, out: Path, when) -> bool:
    """Run ``cmd``; SIGKILL it the moment ``when`` holds.  True if it was killed, False if it ended first."""
    ino = os.stat(out).st_ino
    # each publishing step held 50 ms: an idle machine publishes in milliseconds, faster than a kill lands
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1",
               HIPFRAC_TEST_PUBLISH_PAUSE_S="0.05")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    killed = False
    try:
        _wait_for_a_creation(parent, proc)
        # from the staging folder on, publishing takes milliseconds: look in a tight loop
        while proc.poll() is None:
            if when(parent, out, ino, proc.pid):
                proc.send_signal(signal.SIGKILL)
                killed = True
                break
    finally:
        _, err = proc.communicate(timeout=120)
    if not killed:
        assert proc.returncode == 0, err.decode(errors="replace")[-2000:]
    return killed


@pytest.mark.slow
def test_sigkill_at_any_step_leaves_old_or_new_set(a_set, b_hip, b_assessment, tmp_path):
    a_folder, hash_a = a_set
    hash_b = b_assessment.case_hash
    assert hash_a != hash_b
    parent = tmp_path / "reports"
    parent.mkdir()
    out = parent / "out"
    cmd = _cli(b_hip, out)
    outcomes, left_behind = {}, []
    for point, when in KILL_POINTS.items():
        # the kill is timed on files appearing: a busy machine may finish first, so allow a few tries
        for _ in range(3):
            shutil.rmtree(out, ignore_errors=True)
            _copy_set(a_folder, out)
            before = set(_staging(parent))
            killed = _run_and_kill(cmd, parent, out, when)
            found = _assert_complete_set(out, {hash_a, hash_b})
            now = set(_staging(parent))
            # a new run removes what the earlier killed runs left behind (their processes are dead)
            assert not (before & now), (point, sorted(before & now))
            left_behind += sorted(now)
            outcome = "A" if found == hash_a else "B"
            if killed and EXPECTED.get(point, outcome) == outcome:
                outcomes[point] = outcome
                break
        else:
            pytest.fail(f"the kill point {point!r} was never reached in 3 runs")
    # the kills landed on both sides of the swap, and before it the killed run left its staging folder
    assert set(outcomes.values()) == {"A", "B"} and left_behind, outcomes
    # an uninterrupted run publishes B and removes every leftover
    proc = subprocess.run(cmd, capture_output=True, timeout=120)
    assert proc.returncode == 0, proc.stderr.decode(errors="replace")[-2000:]
    assert _assert_complete_set(out, {hash_b}) == hash_b
    assert sorted(os.listdir(parent)) == ["out"]


# --- refusals: the output folder is the report's, nobody else's ------------------------------------------

def test_another_cases_report_is_refused_unless_replacing_is_chosen(b_assessment, a_set, tmp_path):
    """B's report into A's folder is refused naming both cases, A's files untouched; replace=True replaces it."""
    out = _copy_set(a_set[0], tmp_path / "out")
    before = _snapshot(out)
    for call in (lambda: report.prepare_output_folder(out, case_hash=b_assessment.case_hash),
                 lambda: report.write_report(b_assessment, out)):
        with pytest.raises(OutputError, match="holds the report of another case") as exc:
            call()
        assert a_set[1][:12] in str(exc.value) and b_assessment.case_hash[:12] in str(exc.value)
        assert "\n" not in str(exc.value)
    assert _snapshot(out) == before
    assert sorted(os.listdir(tmp_path)) == ["out"]
    # the same case again is not "another case": it replaces its own earlier set
    report.write_report(b_assessment, out, replace=True)
    assert report.read_report_set(out)["case_hash"] == b_assessment.case_hash
    report.write_report(b_assessment, out)
    assert report.read_report_set(out)["case_hash"] == b_assessment.case_hash


def test_folder_with_a_users_file_is_refused_and_untouched(b_assessment, a_set, tmp_path):
    out = _copy_set(a_set[0], tmp_path / "out")
    (out / "notes.txt").write_text("my own notes\n")
    before = _snapshot(out)
    for call in (lambda: report.prepare_output_folder(out),
                 lambda: report.write_report(b_assessment, out, replace=True)):
        with pytest.raises(OutputError, match=r"holds 1 item\(s\) that are not part of an earlier report "
                                              r"\(e\.g\. 'notes\.txt'\)") as exc:
            call()
        assert "\n" not in str(exc.value)
    assert _snapshot(out) == before
    assert sorted(os.listdir(tmp_path)) == ["out"]  # no staging folder either


def test_cli_refuses_a_users_folder_in_one_line(b_hip, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "thesis.docx").write_bytes(b"years of work")
    proc = subprocess.run(_cli(b_hip, out), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hipfrac: error: the output folder"), proc.stderr
    assert "'thesis.docx'" in lines[0] and "Traceback" not in proc.stderr
    assert os.listdir(out) == ["thesis.docx"] and (out / "thesis.docx").read_bytes() == b"years of work"
    assert os.listdir(tmp_path) == ["out"]


def test_a_file_named_like_a_report_but_not_ours_is_refused(b_assessment, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.json").write_text('{"my": "data"}')
    (out / "report.pdf").write_bytes(b"%PDF-1.4 someone else's paper")
    with pytest.raises(OutputError, match=r"holds 2 item\(s\)"):
        report.write_report(b_assessment, out, replace=True)
    assert (out / "report.json").read_text() == '{"my": "data"}'


def _a_file(d):
    (d / "f").write_text("x")
    return d / "f"


def _through_a_file(d):
    return _a_file(d) / "out"


def _symlink_loop(d):
    os.symlink(d / "l2", d / "l1")
    os.symlink(d / "l1", d / "l2")
    return d / "l1" / "out"


def _a_staging_folder(d):
    return publish._staging_path(d, "out")


@pytest.mark.parametrize("make, message", [
    (_a_file, "is a file; expected a folder"),
    (_through_a_file, "is inside a file"),
    (_symlink_loop, "is a loop of symbolic links"),
    (lambda d: Path("/"), "is the root of the file system"),
    (_a_staging_folder, "is a hipfrac staging folder"),
])
def test_unusable_output_paths_are_refused_in_one_line(tmp_path, make, message):
    target = make(tmp_path)
    with pytest.raises(OutputError, match=message) as exc:
        report.prepare_output_folder(target)
    assert "\n" not in str(exc.value)


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_unwritable_parent_is_refused(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(OutputError, match="not writable"):
            report.prepare_output_folder(ro / "out")
    finally:
        ro.chmod(0o755)


def test_absent_empty_and_earlier_set_are_accepted(a_set, tmp_path):
    (tmp_path / "empty").mkdir()
    _copy_set(a_set[0], tmp_path / "earlier")
    for name in ("new/deeper", "empty", "earlier"):
        assert report.prepare_output_folder(tmp_path / name) == (tmp_path / name).resolve()
        assert not (tmp_path / "new").exists()  # a check only: nothing is created


# --- the published set -------------------------------------------------------------------------------------

def test_every_file_carries_the_case_hash_and_json_lists_its_siblings(b_assessment, b_set):
    from pypdf import PdfReader

    rep = json.loads((b_set / "report.json").read_text())
    assert rep["case_hash"] == b_assessment.case_hash
    assert set(rep["report"]["sha256"]) == {"report.pdf", "report.html"}
    report.validate_report(rep)
    pdf = PdfReader(str(b_set / "report.pdf"))
    assert b_assessment.case_hash in pdf.metadata.subject
    assert b_assessment.case_hash in "".join(p.extract_text() for p in pdf.pages).replace("\n", "")
    html = (b_set / "report.html").read_text()
    assert f'<meta name="hipfrac-case-hash" content="{b_assessment.case_hash}">' in html
    assert report.read_report_set(b_set)["case_hash"] == b_assessment.case_hash


def test_reader_names_the_mismatch_of_a_hand_mixed_set(a_set, b_set, tmp_path):
    a_folder, hash_a = a_set
    mixed = _copy_set(a_folder, tmp_path / "mixed")
    shutil.copy(b_set / "report.pdf", mixed / "report.pdf")
    with pytest.raises(OutputError, match=r"is mixed: report\.pdf is not the file whose SHA-256 report\.json lists"):
        report.read_report_set(mixed)
    # the JSON edited to list the foreign PDF's digest: the PDF still names another case
    rep = json.loads((mixed / "report.json").read_text())
    rep["report"]["sha256"]["report.pdf"] = json.loads((b_set / "report.json").read_text())["report"]["sha256"][
        "report.pdf"]
    (mixed / "report.json").write_text(json.dumps(rep))
    with pytest.raises(OutputError, match=rf"report\.pdf carries case hash .*, report\.json {hash_a[:12]}"):
        report.read_report_set(mixed)

    incomplete = _copy_set(a_folder, tmp_path / "incomplete")
    (incomplete / "report.html").unlink()
    with pytest.raises(OutputError, match=r"is incomplete: report\.html is missing"):
        report.read_report_set(incomplete)
    with_tmp = _copy_set(a_folder, tmp_path / "with_tmp")
    (with_tmp / ".report.pdf.x1y2.tmp").write_bytes(b"%PDF-")
    with pytest.raises(OutputError, match=r"is mixed: '\.report\.pdf\.x1y2\.tmp' is not part of the set"):
        report.read_report_set(with_tmp)
    with pytest.raises(OutputError, match=r"report\.json is missing"):
        report.read_report_set(tmp_path)


# --- failures inside the process, the fallback, the leftovers ----------------------------------------------

def _fail_on(monkeypatch, name, exc, *, after=0):
    real = getattr(publish, name)
    calls = []

    def flaky(*a, **k):
        calls.append(a)
        if len(calls) > after:
            raise exc
        return real(*a, **k)

    monkeypatch.setattr(publish, name, flaky)


@pytest.mark.parametrize("name, after", [("_write_staged", 1), ("_renameat2", 0), ("_fsync_dir", 0)])
def test_failure_while_publishing_keeps_the_earlier_set(b_assessment, a_set, tmp_path, monkeypatch, name, after):
    out = _copy_set(a_set[0], tmp_path / "out")
    before = _snapshot(out)
    _fail_on(monkeypatch, name, OSError(errno.EIO, "disk failed"), after=after)
    with pytest.raises(OSError, match="disk failed"):
        report.write_report(b_assessment, out, replace=True)
    assert _snapshot(out) == before
    assert sorted(os.listdir(tmp_path)) == ["out"]


@pytest.mark.parametrize("exchange", ["renameat2", "fallback"])
def test_failure_after_the_swap_leaves_the_new_set_and_no_leftover(b_assessment, a_set, tmp_path, monkeypatch,
                                                                   exchange):
    out = _copy_set(a_set[0], tmp_path / "out")
    if exchange == "fallback":
        _fail_on(monkeypatch, "_renameat2", OSError(errno.EINVAL, "Invalid argument"))
    _fail_on(monkeypatch, "_fsync_dir", OSError(errno.EIO, "disk failed"), after=1)  # the parent's fsync
    with pytest.raises(OSError, match="disk failed"):
        report.write_report(b_assessment, out, replace=True)
    assert _assert_complete_set(out, {b_assessment.case_hash})
    assert sorted(os.listdir(tmp_path)) == ["out"]


def test_interrupt_while_publishing_leaves_no_staging_folder(b_assessment, tmp_path, monkeypatch):
    _fail_on(monkeypatch, "_write_staged", KeyboardInterrupt(), after=2)
    with pytest.raises(KeyboardInterrupt):
        report.write_report(b_assessment, tmp_path / "out")
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("exchange", ["renameat2", "fallback"])
def test_a_file_appearing_during_the_write_is_never_swapped_away(b_assessment, a_set, tmp_path, monkeypatch,
                                                                 exchange):
    out = _copy_set(a_set[0], tmp_path / "out")
    if exchange == "fallback":
        _fail_on(monkeypatch, "_renameat2", OSError(errno.EINVAL, "Invalid argument"))
    real = publish._write_staged

    def user_saves_a_file(folder, name, data, *mode):
        if not (out / "notes.txt").exists():
            (out / "notes.txt").write_text("saved meanwhile")
        real(folder, name, data, *mode)

    monkeypatch.setattr(publish, "_write_staged", user_saves_a_file)
    expected = {**_snapshot(out), "notes.txt": b"saved meanwhile"}
    with pytest.raises(OutputError, match="changed while the report was being written"):
        report.write_report(b_assessment, out, replace=True)
    assert _snapshot(out) == expected  # the earlier set and the user's file, untouched
    assert sorted(os.listdir(tmp_path)) == ["out"]


@pytest.mark.parametrize("existing", [True, False])
def test_rename_fallback_without_renameat2(b_assessment, a_set, tmp_path, monkeypatch, existing):
    out = tmp_path / "out"
    if existing:
        _copy_set(a_set[0], out)
    _fail_on(monkeypatch, "_renameat2", OSError(errno.ENOSYS, "Function not implemented"))
    report.write_report(b_assessment, out, replace=True)
    assert _assert_complete_set(out, {b_assessment.case_hash})
    assert sorted(os.listdir(tmp_path)) == ["out"]


def test_publishing_refuses_a_symlinked_output_folder(b_assessment, a_set, tmp_path):
    """A link as the output folder is refused (issue 21): the link and the set it points to stay as they were."""
    real = _copy_set(a_set[0], tmp_path / "real")
    (tmp_path / "link").symlink_to(real)
    for replace in (False, True):
        with pytest.raises(OutputError, match="is a symbolic link"):
            report.write_report(b_assessment, tmp_path / "link", replace=replace)
    assert os.readlink(tmp_path / "link") == str(real)
    assert _assert_complete_set(real, {a_set[1]})


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_leftovers_of_a_crash_are_removed_and_never_read_as_a_report(b_assessment, a_set, tmp_path):
    def staging_of(pid):
        name = publish._staging_path(tmp_path, "out").name.rsplit("-", 2)
        return tmp_path / f"{name[0]}-{pid}-{name[2]}"

    dead = _copy_set(a_set[0], staging_of(_dead_pid()))  # killed right after its exchange
    (dead / "report.pdf").write_bytes(b"%PDF-1.4 trunc")  # ... or mid-write
    alive = staging_of(os.getppid())
    alive.mkdir()
    (alive / "report.json").write_text("{")  # another live process, mid-write
    users = staging_of(_dead_pid())
    users.mkdir()
    (users / "report.json").write_text("{")
    (users / "mine.txt").write_text("not hipfrac's")
    with pytest.raises(OutputError, match="is a hipfrac staging folder"):
        report.read_report_set(dead)
    report.write_report(b_assessment, tmp_path / "out")
    assert not dead.exists()
    assert os.listdir(alive) == ["report.json"]
    assert os.listdir(users) == ["mine.txt"]  # what is not ours stays
    assert _assert_complete_set(tmp_path / "out", {b_assessment.case_hash})


def test_a_failed_write_names_the_folder_asked_for_not_the_staging_folder(b_assessment, tmp_path, monkeypatch):
    """A full disk while staging names ``out``; the hidden staging name never reaches the user (issue 20)."""
    def full(staging, name, data, private=False):
        raise OSError(errno.ENOSPC, "No space left on device", str(Path(staging) / name))

    monkeypatch.setattr(publish, "_write_staged", full)
    with pytest.raises(OSError) as e:
        report.write_report(b_assessment, tmp_path / "out")
    assert e.value.errno == errno.ENOSPC and "staging" not in str(e.value)
    assert Path(e.value.filename).name == "out"
    assert os.listdir(tmp_path) == []
