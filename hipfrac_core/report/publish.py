"""Publish a set of files as the whole contents of a folder, all together or not at all.

A reader of the output folder sees either the complete earlier set or the
complete new one, never a mix, and never a temporary file inside it:

1. every file is written (and fsynced) into a fresh *staging folder* created
   beside the output folder -- same parent, so the same file system -- under
   a hidden name ``.<out>.hipfrac-staging-<host>-<pid>-<random>``;
2. the staging folder is swapped with the output folder in one step: Linux
   ``renameat2(RENAME_EXCHANGE)`` when the output folder exists, a
   ``renameat2(RENAME_NOREPLACE)`` (plain :func:`os.rename` where that is
   unsupported) when it does not; the parent is fsynced;
3. the earlier contents, now under the staging name, are deleted.

The output folder is owned by the set: it must be absent, empty, or hold only
files the caller *recognises* as an earlier set of its own
(:func:`check_target`); anything else is refused before any work starts and
re-checked after the swap -- a file that appeared in the meantime is swapped
back, never deleted.  Only regular files with the set's own names are ever
deleted.

Fallback where ``RENAME_EXCHANGE`` is not supported (errno EINVAL, ENOSYS,
ENOTSUP: some file systems such as older NFS, or no ``renameat2`` in the C
library, or not Linux): the output folder is renamed aside to a staging name
and the staging folder renamed into its place.  Readers then never see a
mix either, but for the moment between the two renames the output folder is
absent; a crash exactly there leaves it absent, with the earlier set in a
stale staging folder that the next publish deletes.

A ``kill -9`` cannot clean up after itself.  Every publish therefore first
deletes the stale staging folders in its parent: those whose creating
process (the ``<pid>``, on this host: ``<host>`` is a short hash of the host
name, so that a folder shared between machines never loses another host's
in-progress staging folder) is no longer alive.
"""
from __future__ import annotations

import ctypes
import errno
import hashlib
import os
import re
import secrets
import socket
import stat
import sys
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Callable, Collection, Mapping

from hipfrac_core.errors import OutputError, UnsafePathError

__all__ = ["Target", "check_target", "refuse_link", "publish_folder", "remove_stale_staging", "is_staging_name",
           "STAGING_MARK"]

#: Every staging folder's name contains this mark (and starts with a dot).
STAGING_MARK = ".hipfrac-staging-"
_STAGING_RE = re.compile(r"^\..*" + re.escape(STAGING_MARK) + r"(?P<host>[0-9a-f]{8})-(?P<pid>\d+)-[0-9a-f]{12}$")

_AT_FDCWD = -100
_RENAME_NOREPLACE = 1
_RENAME_EXCHANGE = 2
# errno values meaning "this kernel / file system / C library cannot do it", as opposed to a real failure
_UNSUPPORTED = {errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP}

#: A predicate telling whether an existing regular file belongs to an earlier set of the caller's.
Recognise = Callable[[Path], bool]


@dataclass(frozen=True)
class Target:
    """An output folder that passed :func:`check_target`.

    Attributes
    ----------
    path : Path
        The folder with symbolic links resolved (where the set is published).
    shown : str
        The folder as the caller named it, for messages.
    exists : bool
        Whether it exists now (otherwise its parent exists or can be created).
    """

    path: Path
    shown: str
    exists: bool


def _crash_test_pause() -> None:
    """Hold each publishing step for ``HIPFRAC_TEST_PUBLISH_PAUSE_S`` seconds (unset: no pause).

    The SIGKILL test (tests/report/test_report_set_atomic.py) kills ``hipfrac
    assess`` at each step of publishing; on an idle machine the whole publish
    takes a few milliseconds, less than it takes to see a step and land a kill.
    """
    pause = os.environ.get("HIPFRAC_TEST_PUBLISH_PAUSE_S")
    if pause:
        time.sleep(float(pause))


def is_staging_name(name: str) -> bool:
    """Whether ``name`` is a staging folder's name (never a report folder).

    >>> is_staging_name(".out.hipfrac-staging-0a1b2c3d-123-0123456789ab"), is_staging_name("out")
    (True, False)
    """
    return _STAGING_RE.match(name) is not None


@lru_cache(maxsize=1)
def _host_tag() -> str:
    return hashlib.sha256(socket.gethostname().encode("utf-8", "replace")).hexdigest()[:8]


def _staging_path(parent: Path, out_name: str) -> Path:
    # the out name is only a hint for a human looking at the parent; cut so the whole name fits NAME_MAX
    return parent / f".{out_name[:100]}{STAGING_MARK}{_host_tag()}-{os.getpid()}-{secrets.token_hex(6)}"


def _refuse(shown: str, why: str) -> OutputError:
    return OutputError(f"the output folder {shown!r} {why}")


def _foreign_entries(folder: Path, recognise: Recognise) -> list[str]:
    """Names in ``folder`` that are not a recognised file of an earlier set (all of it, if not a folder)."""
    try:
        st = os.lstat(folder)
    except FileNotFoundError:
        return []
    if not stat.S_ISDIR(st.st_mode):
        return [folder.name]
    with os.scandir(folder) as it:
        return sorted(e.name for e in it
                      if not (e.is_file(follow_symlinks=False) and recognise(Path(e.path))))


def refuse_link(out_dir) -> None:
    """Refuse (:class:`OutputError`, one line) an output path that is itself a symbolic link, dangling or not.

    A link is re-pointed by whoever owns its folder: between the check and the
    write the files could land anywhere, and a dangling link would create its
    target.  So nothing is written through one; the link and its target are
    left as they are.  (Links in the folders above it are the user's layout
    and are followed.)
    """
    shown = os.fspath(out_dir)
    if not shown or not os.path.islink(shown):
        return
    try:
        os.stat(shown)
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise _refuse(shown, "is a loop of symbolic links; expected a folder") from None
        raise _refuse(shown, f"is a symbolic link to nothing ({os.readlink(shown)!r}); expected a folder (not a "
                             "link), which is created when missing") from None
    raise _refuse(shown, f"is a symbolic link (to {os.readlink(shown)!r}); expected the folder itself, not a link "
                         "to it")


def check_target(out_dir, *, recognise: Recognise, expected: str) -> Target:
    """Check that a set can be published into ``out_dir``; raise :class:`OutputError` (one line) if not.

    Parameters
    ----------
    out_dir : path-like
        The output folder.  A symbolic link is refused (:func:`refuse_link`);
        links in the folders above it are followed.
    recognise : callable
        ``recognise(path) -> bool`` for a regular file in an existing output
        folder: True when it is part of an earlier set that may be replaced.
    expected : str
        What the folder may hold, for the refusal message (e.g. "only an
        earlier hipfrac report (report.json, report.pdf, report.html)").

    Returns
    -------
    Target
    """
    shown = os.fspath(out_dir)
    if not shown:
        raise OutputError("no output folder given; expected a folder path")
    refuse_link(shown)  # before anything else looks through it
    real = Path(os.path.realpath(shown))
    if is_staging_name(real.name):
        # another publish's clean-up may delete it at any moment
        raise _refuse(shown, "is a hipfrac staging folder (a leftover of an interrupted write); expected a folder "
                             "for the report files")
    try:
        st = os.stat(real)
    except FileNotFoundError:
        st = None
    except NotADirectoryError:
        raise _refuse(shown, "is inside a file; expected a path made of folders") from None
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise _refuse(shown, "is a loop of symbolic links; expected a folder") from None
        raise _refuse(shown, f"cannot be used ({e.strerror}); expected a folder") from None
    if real.parent == real:
        raise _refuse(shown, "is the root of the file system; expected a folder for the report files")
    if st is None:
        # the nearest existing ancestor must be a writable folder: the missing ones are created in it
        anc = next(p for p in real.parents if os.path.lexists(p))
        if not anc.is_dir():
            raise _refuse(shown, "is inside a file; expected a path made of folders")
        if not os.access(anc, os.W_OK | os.X_OK):
            raise _refuse(shown, f"cannot be created: {str(anc)!r} is not writable")
        return Target(real, shown, False)
    if not stat.S_ISDIR(st.st_mode):
        raise _refuse(shown, "is a file; expected a folder for the report files")
    if os.stat(real.parent).st_dev != st.st_dev:
        # the swap needs the staging folder on the same file system, beside the output folder
        raise _refuse(shown, "is a mount point; expected a folder inside it")
    if not os.access(real.parent, os.W_OK | os.X_OK):
        raise _refuse(shown, f"cannot be replaced: its parent {str(real.parent)!r} is not writable")
    if not os.access(real, os.R_OK | os.W_OK | os.X_OK):
        raise _refuse(shown, "is not writable")
    foreign = _foreign_entries(real, recognise)
    if foreign:
        raise _refuse(shown, f"holds {len(foreign)} item(s) that are not part of an earlier report "
                             f"(e.g. {foreign[0]!r}); expected a new or empty folder, or {expected}")
    return Target(real, shown, True)


@lru_cache(maxsize=1)
def _libc_renameat2():
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2  # glibc >= 2.28
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


def _renameat2(src: Path, dst: Path, flags: int) -> None:
    fn = _libc_renameat2()
    if fn is None:
        raise OSError(errno.ENOSYS, "renameat2 is not available", str(src), None, str(dst))
    if fn(_AT_FDCWD, os.fsencode(src), _AT_FDCWD, os.fsencode(dst), flags) != 0:
        e = ctypes.get_errno()
        raise OSError(e, os.strerror(e), str(src), None, str(dst))


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_staged(folder: Path, name: str, data: bytes, private: bool = False) -> None:
    # O_EXCL | O_NOFOLLOW: the staging folder is ours alone; 0o666 & umask is what a plain open() gives,
    # 0o600 (owner only) a file that holds identifiers
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    fd = os.open(folder / name, flags, 0o600 if private else 0o666)
    if private:  # a umask can only remove bits, but say so explicitly: the mode is the point
        os.fchmod(fd, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


def _remove_ours(folder: Path, names: Collection[str]) -> None:
    """Delete the regular files named ``names`` in ``folder``, then the folder if that emptied it.

    Anything else is left where it is: it is not ours to delete.
    """
    try:
        entries = list(os.scandir(folder))
    except (FileNotFoundError, NotADirectoryError):
        return
    for e in entries:
        if e.name in names and e.is_file(follow_symlinks=False):
            try:
                os.unlink(e.path)
            except FileNotFoundError:
                pass
    try:
        os.rmdir(folder)
    except FileNotFoundError:
        pass
    except OSError as e:
        if e.errno not in (errno.ENOTEMPTY, errno.EEXIST):
            raise


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def remove_stale_staging(parent, names: Collection[str]) -> None:
    """Delete the staging folders in ``parent`` left by dead processes of this host (e.g. after ``kill -9``).

    Only the regular files named ``names`` and then the emptied folder are
    deleted; a staging folder of a live process, of another host, or holding
    anything else is left alone.
    """
    try:
        it = list(os.scandir(parent))
    except (FileNotFoundError, NotADirectoryError):
        return
    for e in it:
        m = _STAGING_RE.match(e.name)
        if m is None or m["host"] != _host_tag() or not e.is_dir(follow_symlinks=False):
            continue
        pid = int(m["pid"])
        if pid == os.getpid() or _pid_alive(pid):
            continue  # in progress (another thread of ours, or another process)
        try:
            _remove_ours(Path(e.path), names)
        except OSError:
            pass  # not ours to fix (permissions); it is never mistaken for a report


def _swap_existing(staging: Path, target: Path, recognise: Recognise, shown: str) -> Path:
    """Put ``staging`` at ``target`` (which exists); return the path now holding the earlier contents."""
    try:
        _renameat2(staging, target, _RENAME_EXCHANGE)
    except OSError as e:
        if e.errno not in _UNSUPPORTED:
            raise
    else:
        if _foreign_entries(staging, recognise):
            # someone put a file into the output folder after it was checked: give it back untouched
            _renameat2(staging, target, _RENAME_EXCHANGE)
            raise _refuse(shown, "changed while the report was being written (a file that is not part of a "
                                 "report appeared); nothing was published")
        return staging
    # fallback: rename the earlier folder aside, then the staging folder into its place
    aside = _staging_path(target.parent, target.name)
    os.rename(target, aside)
    try:
        if _foreign_entries(aside, recognise):
            raise _refuse(shown, "changed while the report was being written (a file that is not part of a "
                                 "report appeared); nothing was published")
        os.rename(staging, target)
    except BaseException:  # any interruption, KeyboardInterrupt too: put the earlier set back, then re-raise
        os.rename(aside, target)
        raise
    return aside


def _swap_absent(staging: Path, target: Path) -> bool:
    """Rename ``staging`` to ``target`` (absent when checked); False if a folder appeared there meanwhile."""
    try:
        _renameat2(staging, target, _RENAME_NOREPLACE)
    except OSError as e:
        if e.errno == errno.EEXIST:
            return False
        if e.errno not in _UNSUPPORTED:
            raise
        try:
            os.rename(staging, target)  # replaces at most an empty folder that appeared meanwhile
        except OSError as e2:
            if e2.errno in (errno.ENOTEMPTY, errno.EEXIST):
                return False
            raise
    return True


def _names_staging(e: OSError, parent: Path) -> bool:
    """Whether the OSError ``e`` names a path in a staging folder of ``parent`` (either of its file names)."""
    for f in (e.filename, e.filename2):
        if f is None:
            continue
        try:
            rel = Path(os.fsdecode(f)).relative_to(parent)
        except ValueError:
            continue
        if rel.parts and is_staging_name(rel.parts[0]):
            return True
    return False


def publish_folder(out_dir, files: Mapping[str, bytes], *, recognise: Recognise, owned_names: Collection[str],
                   expected: str, private: bool = False) -> dict[str, Path]:
    """Make ``files`` (name -> bytes) the whole contents of ``out_dir``, atomically as a set.

    Parameters
    ----------
    out_dir : path-like
        The output folder (see :func:`check_target` for what it may hold).
    files : mapping of str to bytes
        Plain file names (no folders) and their contents.
    recognise, expected
        As in :func:`check_target`.
    owned_names : collection of str
        Every name a file of such a set can have: only regular files with
        these names are ever deleted (earlier contents, stale staging folders).
    private : bool
        The files hold identifiers: each is written mode 0600 (owner only).

    Returns
    -------
    dict of str to Path
        name -> published path (symbolic links of ``out_dir`` resolved).

    Raises
    ------
    OutputError
        The folder cannot take the set (nothing is published then).
    OSError
        The file system failed; the output folder is as it was, or holds
        the complete new set if the failure came after the swap.
    """
    for name in files:
        if name in ("", ".", "..") or any(sep in name for sep in ("/", os.sep, os.altsep or "/")):
            raise UnsafePathError(f"{name!r} is not a plain file name; expected a name inside the output folder")
    owned = set(owned_names) | set(files)
    target = check_target(out_dir, recognise=recognise, expected=expected)
    path = target.path
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_staging(path.parent, owned)
    staging = _staging_path(path.parent, path.name)
    os.mkdir(staging, 0o777)
    _crash_test_pause()
    old = None
    try:
        for name, data in files.items():
            _write_staged(staging, name, data, private)
            _crash_test_pause()
        for attempt in range(2):
            if target.exists:
                # the published folder keeps the permissions the user gave the earlier one
                os.chmod(staging, stat.S_IMODE(os.stat(path).st_mode))
            _fsync_dir(staging)
            if target.exists:
                old = _swap_existing(staging, path, recognise, target.shown)
                break
            if _swap_absent(staging, path):
                break
            # another process created the folder after the check: judge what it holds, then swap with it
            target = check_target(out_dir, recognise=recognise, expected=expected)
            if not target.exists:
                raise _refuse(target.shown, "keeps appearing and disappearing; nothing was published")
        else:
            raise _refuse(target.shown, "keeps changing while the report is written; nothing was published")
        _fsync_dir(path.parent)
    except BaseException as e:  # any interruption: remove only our own staged files, then re-raise it
        # before the swap the staging folder holds our staged files (also after a swap back); after
        # the swap, the earlier set -- under the staging name, or a second one in the rename fallback
        for leftover in {staging} if old is None else {staging, old}:
            _remove_ours(leftover, owned)
        if isinstance(e, OSError) and _names_staging(e, path.parent):
            # the hidden staging name is ours, not the user's: name the folder they asked for
            raise OSError(e.errno, e.strerror, target.shown) from e
        raise
    if old is not None:
        _remove_ours(old, owned)
    return {name: path / name for name in files}
