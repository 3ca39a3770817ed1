"""Outputs never touch inputs, and a folder meshprep did not write is never replaced.

Every command resolves the paths it will write (files and folders, through symlinks and
hard links) against every path it reads — the meshes, the manifest and the files it names,
the probe images, a baked package or buffers folder, a head-position file — before any work,
and refuses an overlap with one line naming both (:func:`check_overlap`). A folder a stage
writes whole (a buffers folder, a baked package, a synthetic scene) is replaced only when it
is empty or holds meshprep's marker file (:data:`MARKER`), which every such folder gets;
a non-empty folder without it needs ``--force``, and even then an input inside it is refused.

``meshprep run`` marks its folder with :data:`RUN_MARKER` and holds :class:`RunLock` on it
while it runs: a second run into the same folder exits with the holder's pid.
"""

import contextlib
import errno
import json
import os
import socket
import time
from pathlib import Path

from meshprep.infra.errors import InputError

#: the file every folder a meshprep stage writes whole holds (its content is fixed: outputs
#: stay byte-identical between runs)
MARKER = ".meshprep"
MARKER_TEXT = "written by meshprep; a folder with this file may be replaced by the next run\n"
#: the marker of a ``meshprep run`` folder
RUN_MARKER = ".meshprep-run"
#: files that mark a folder as meshprep's when older versions wrote it (run caches, stage folders)
LEGACY_MARKERS = (".meshprep-hashes.json", ".key")
LOCK_NAME = ".meshprep-run.lock"


def real(path):
    """``path`` absolute, with every symlink resolved (the part that does not exist yet kept)."""
    return Path(os.path.realpath(os.path.expanduser(str(path))))


def _same(a, b):
    if a == b:
        return True
    try:
        return os.path.samefile(a, b)  # hard links
    except OSError:
        return False


def _within(child, parent):
    return child == parent or parent in child.parents


def overlap(out, out_folder, inp):
    """Whether writing ``out`` (a folder written whole when ``out_folder``) can change or
    remove the file ``inp``; both resolved by :func:`real`."""
    return _same(out, inp) or (out_folder and _within(inp, out))


def _expand(label, path, folder):
    """An input folder read whole stands for itself and every file in it."""
    p = real(path)
    yield label, p
    if folder and p.is_dir():
        for f in sorted(p.rglob("*")):
            yield f"{label}: {f.name}", real(f)


def check_overlap(outputs, inputs):
    """Refuse outputs that would touch inputs: an output file that is an input file (the
    same path, through symlinks, or a hard link to it), or an output folder (replaced whole)
    that holds an input. A new file written into an input folder is not an overlap.

    Parameters
    ----------
    outputs : iterable of (label, path, is_folder) — what will be written (``label`` is how
        the user named it, e.g. ``-o``)
    inputs : iterable of (label, path, is_folder) — everything read (a folder: all its files)
    """
    ins = [pair for label, p, folder in inputs if p is not None for pair in _expand(label, p, folder)]
    for label, p, folder in outputs:
        if p is None:
            continue
        out = real(p)
        for in_label, inp in ins:
            if overlap(out, bool(folder), inp):
                what = "is" if _same(out, inp) else "holds"
                raise InputError(f"{p} ({label}) {what} an input: {inp} ({in_label}); meshprep never writes over "
                                 "its inputs — choose another output path")


def is_meshprep_folder(path, run=False):
    """Whether ``path`` holds meshprep's marker (``run``: a run folder's)."""
    path = Path(path)
    names = (RUN_MARKER, LOCK_NAME) if run else (MARKER, RUN_MARKER, LOCK_NAME)
    return any((path / n).is_file() for n in names + LEGACY_MARKERS)


def check_replaceable(path, force=False, what="the output folder", run=False):
    """Refuse, before any work, to fill or replace the existing folder ``path`` unless it is
    empty, holds meshprep's marker, or ``force`` is given."""
    path = Path(path)
    if not path.exists():
        return
    if not path.is_dir():
        raise InputError(f"{path} exists and is not a folder")
    if force or not any(path.iterdir()) or is_meshprep_folder(path, run):
        return
    raise InputError(f"{path} ({what}) is not empty and was not written by meshprep; give a new or empty folder, "
                     "or pass --force to use it anyway (inputs inside it are still refused)")


def write_marker(folder, run=False):
    """Mark ``folder`` as meshprep's (fixed content)."""
    name = RUN_MARKER if run else MARKER
    (Path(folder) / name).write_text(MARKER_TEXT)


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class RunLock:
    """An exclusive lock on a run folder (``fcntl.flock`` on :data:`LOCK_NAME`, which holds
    the holder's pid, host and start time). The kernel drops the lock when the holder dies,
    so a lock file left by a killed run is stale and taken over. Local file systems only:
    ``flock`` is not shared between hosts on every network file system.

    >>> with RunLock("run_folder"):  # doctest: +SKIP
    ...     ...
    """

    def __init__(self, folder):
        self.path = Path(folder) / LOCK_NAME
        self.fh = None
        self.stale = None

    def __enter__(self):
        import fcntl

        self.path.parent.mkdir(parents=True, exist_ok=True)
        fh = open(self.path, "a+")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                fh.close()
                raise
            fh.seek(0)
            holder = _parse(fh.read())
            fh.close()
            who = (f"pid {holder['pid']} on {holder['host']}, since {holder['since']}" if holder
                   else "another process")
            raise InputError(f"{self.path.parent}: another meshprep run is writing this folder ({who}); wait for it "
                             "to finish or choose another -o folder") from None
        fh.seek(0)
        old = _parse(fh.read())
        if old and old.get("host") == socket.gethostname() and not _alive(old.get("pid", -1)):
            self.stale = old
        fh.seek(0)
        fh.truncate()
        fh.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                             "since": time.strftime("%Y-%m-%dT%H:%M:%S%z")}) + "\n")
        fh.flush()
        self.fh = fh
        return self

    def __exit__(self, *exc):
        import fcntl

        with contextlib.suppress(OSError):
            self.fh.seek(0)
            self.fh.truncate()
            self.fh.flush()
        fcntl.flock(self.fh, fcntl.LOCK_UN)
        self.fh.close()
        self.fh = None
        return False


def _parse(text):
    try:
        d = json.loads(text)
        return d if isinstance(d, dict) and "pid" in d else None
    except ValueError:
        return None
