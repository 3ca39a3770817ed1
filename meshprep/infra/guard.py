"""Outputs never touch inputs, and a folder meshprep did not write is never replaced.

Every command resolves the paths it will write (files and folders, through symlinks and
hard links; and the files a writer adds beside a mesh: its MTL and atlases) against every
path it reads — the meshes and the files they name (MTL libraries, atlases, glTF buffers and
images), the manifest and the files it names, the probe images, a baked package or buffers
folder, a head-position file — before any work, and refuses with one line naming both
(:func:`check_overlap`): an output that is or holds an input, two outputs that are one file
(or one inside a folder another writes whole), an input or output that is not a regular
file or folder (a FIFO would block the reader; a device would be replaced by a file), and an
output inside a run folder that a ``meshprep run`` is writing now.

A folder a stage writes whole (a buffers folder, a baked package, a synthetic scene, a web
site) is replaced only when it is empty or holds meshprep's marker file (:data:`MARKER`),
which names the command that wrote it: a command replaces only a folder of its own kind
(``buffers`` never replaces a scene, a run or a package, even with ``--force``); a non-empty
folder without a marker needs ``--force``, and even then an input inside it is refused.

``meshprep run`` marks its folder with :data:`RUN_MARKER` and holds :class:`RunLock` on it
while it runs: a second run into the same folder exits with the holder's pid, and so does a
command writing anything inside it.
"""

import contextlib
import errno
import fnmatch
import json
import os
import socket
import stat
import time
from pathlib import Path

from meshprep.infra.errors import InputError

#: the file every folder a meshprep stage writes whole holds; it names the command that wrote
#: the folder (:func:`marker_text`: fixed for a command, so outputs stay byte-identical)
MARKER = ".meshprep"
#: what earlier versions wrote in it, naming no command
MARKER_TEXT = "written by meshprep; a folder with this file may be replaced by the next run\n"
#: an output path standing for the files a writer adds beside it, by a glob of their names
#: (``mesh_atlas*``: the atlases a textured mesh is written with)
PATTERN = "pattern"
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


def file_kind(path):
    """What ``path`` is, through symlinks: ``"file"``, ``"folder"``, ``"missing"``, or the
    words for anything else (``"a FIFO (named pipe)"``, ``"a character device"``, ...)."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return "missing"
    except OSError as exc:
        return f"unreadable ({exc.strerror or exc})"
    if stat.S_ISREG(mode):
        return "file"
    if stat.S_ISDIR(mode):
        return "folder"
    for test, words in ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
                        (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return words
    return "not a regular file"


def not_a_file(path):
    """None where ``path`` is a regular file (through symlinks); else what it is instead, as
    the end of a sentence: ``"does not exist"``, ``"is a folder, not a file"``, ``"is a
    symbolic link that leads nowhere (...)"``, ``"is a FIFO (named pipe), not a regular file"``."""
    if os.path.islink(path) and not os.path.exists(path):
        return "is a symbolic link that leads nowhere (a loop, or its target is missing)"
    kind = file_kind(path)
    if kind == "file":
        return None
    if kind == "missing":
        return "does not exist"
    if kind == "folder":
        return "is a folder, not a file"
    return f"is {kind}, not a regular file"


def check_regular(path, label):
    """Refuse to read ``path`` unless it is a regular file or folder (or missing: the reader
    says so): a FIFO would block the reader forever, a device is no one's data."""
    kind = file_kind(path)
    if kind not in ("file", "folder", "missing"):
        raise InputError(f"{path} ({label}) is {kind}, not a regular file; meshprep reads only regular files "
                         "and folders — give the file itself")


def _expand(label, path, folder):
    """An input folder read whole stands for itself and every file in it."""
    p = real(path)
    yield label, p
    if folder and p.is_dir():
        for f in sorted(p.rglob("*")):
            yield f"{label}: {f.name}", real(f)


def _matches(pattern, inp):
    """Whether the file ``inp`` (resolved) is one that the writer pattern ``pattern`` may write."""
    pat = real(pattern)
    return inp.parent == pat.parent and fnmatch.fnmatchcase(inp.name, pat.name)


def running_run(path):
    """The run folder holding ``path`` (itself or a folder above it) that a ``meshprep run``
    is writing now — its lock is held —, as (folder, holder text), or None."""
    import fcntl

    p = real(path)
    for folder in [p, *p.parents]:
        lock = folder / LOCK_NAME
        if not (folder / RUN_MARKER).is_file() or not lock.is_file():
            continue
        try:
            fh = open(lock)
        except OSError:
            continue
        with fh:
            try:
                fcntl.flock(fh, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except OSError as exc:
                if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    return folder, _holder_words(_parse(fh.read()))
                continue
            fcntl.flock(fh, fcntl.LOCK_UN)
    return None


def check_overlap(outputs, inputs, own_run=None):
    """Refuse outputs that would touch inputs: an output file that is an input file (the
    same path, through symlinks, or a hard link to it), or an output folder (replaced whole)
    that holds an input. A new file written into an input folder is not an overlap. Refuse
    too two outputs that are one file or one inside a folder another writes whole, an input
    or output that is a FIFO, a device or a socket, and an output inside a run folder that a
    ``meshprep run`` is writing (``own_run``: the run folder the caller is about to lock
    itself, whose lock another run holding is :class:`RunLock`'s to say).

    Parameters
    ----------
    outputs : iterable of (label, path, is_folder) — what will be written (``label`` is how
        the user named it, e.g. ``-o``); ``is_folder`` :data:`PATTERN`: ``path``'s name is a
        glob of the files a writer adds beside an output (a mesh's atlases)
    inputs : iterable of (label, path, is_folder) — everything read (a folder: all its files)
    """
    inputs = [(label, p, folder) for label, p, folder in inputs if p is not None]
    outputs = [(label, p, folder) for label, p, folder in outputs if p is not None]
    for label, p, _ in inputs:
        check_regular(p, label)
    ins = [pair for label, p, folder in inputs for pair in _expand(label, p, folder)]
    for in_label, inp in ins:
        check_regular(inp, in_label)
    outs = []
    for label, p, folder in outputs:
        if folder == PATTERN:
            for in_label, inp in ins:
                if _matches(p, inp):
                    raise InputError(f"{inp} ({in_label}) is an input, and {label} would write a file of that name "
                                     "beside it; meshprep never writes over its inputs — choose another output path")
            outs.append((label, p, PATTERN, None))
            continue
        out = real(p)
        kind = file_kind(out)
        if kind not in ("file", "folder", "missing"):
            raise InputError(f"{p} ({label}) is {kind}; meshprep writes only regular files and folders (it would "
                             "replace it with one) — choose another output path")
        for in_label, inp in ins:
            if overlap(out, bool(folder), inp):
                what = "is" if _same(out, inp) else "holds"
                raise InputError(f"{p} ({label}) {what} an input: {inp} ({in_label}); meshprep never writes over "
                                 "its inputs — choose another output path")
        outs.append((label, p, bool(folder), out))
    for i, (label, p, folder, out) in enumerate(outs):
        for other_label, q, other_folder, other in outs[i + 1:]:
            if folder == PATTERN or other_folder == PATTERN:
                pattern, file, file_label, pat_label = (p, other, other_label, label) if folder == PATTERN else \
                    (q, out, label, other_label)
                if file is not None and _matches(pattern, file):
                    raise InputError(f"{file} ({file_label}) is a name {pat_label} writes beside it; give each "
                                     "output its own path")
                continue
            if _same(out, other):
                raise InputError(f"{p} ({label}) and {q} ({other_label}) are one file; give each output its own path")
            for a, a_label, a_folder, b, b_label in ((out, label, folder, other, other_label),
                                                     (other, other_label, other_folder, out, label)):
                if a_folder and _within(b, a):
                    raise InputError(f"{b} ({b_label}) is inside {a} ({a_label}), which is written whole; give "
                                     "each output its own path")
    own = real(own_run) if own_run is not None else None
    for label, p, folder, out in outs:
        held = running_run(p)
        if held is not None and held[0] != own:
            raise InputError(f"{p} ({label}) is inside {held[0]}, which a meshprep run is writing now ({held[1]}); "
                             "wait for it to finish or choose another output path")


def marker_text(owner):
    """The marker of a folder the command ``owner`` wrote (``None``: the earlier text)."""
    if owner is None:
        return MARKER_TEXT
    return f"written by meshprep {owner}; a folder with this file may be replaced by the next meshprep {owner}\n"


def folder_owner(path):
    """Which meshprep command wrote the folder ``path``: ``"run"`` for a run folder, the
    command named by its marker, ``""`` for a marker of an earlier version (it names none),
    ``"a run's stage"`` for a stage folder inside a run, or None (no marker: not meshprep's)."""
    path = Path(path)
    if any((path / n).is_file() for n in (RUN_MARKER, LOCK_NAME, ".meshprep-hashes.json")):
        return "run"
    marker = path / MARKER
    if marker.is_file():
        try:
            text = marker.read_text(errors="replace")[:200]
        except OSError:
            return ""
        head = text.split(";", 1)[0]
        return head[len("written by meshprep "):].strip() if head.startswith("written by meshprep ") else ""
    if (path / ".key").is_file():
        return "a run's stage"
    return None


def is_meshprep_folder(path, run=False):
    """Whether ``path`` holds meshprep's marker (``run``: a run folder's)."""
    owner = folder_owner(path)
    return owner == "run" if run else owner is not None


def check_replaceable(path, force=False, what="the output folder", run=False, owner=None):
    """Refuse, before any work, to fill or replace the existing folder ``path`` unless it is
    empty, was written by the same command (``owner``; ``run``: a run folder), or holds no
    marker and ``force`` is given. A folder another meshprep command wrote (a scene, a run,
    a package, a site) is refused even with ``force``."""
    path = Path(path)
    if not path.exists():
        return
    if not path.is_dir():
        raise InputError(f"{path} exists and is not a folder")
    if not any(path.iterdir()):
        return
    wanted = "run" if run else owner
    found = folder_owner(path)
    if found is None:
        if force:
            return
        raise InputError(f"{path} ({what}) is not empty and was not written by meshprep; give a new or empty folder, "
                         "or pass --force to use it anyway (inputs inside it are still refused)")
    if wanted is None or found == wanted:
        return
    if found == "":
        if force:
            return
        raise InputError(f"{path} ({what}) was written by an earlier meshprep, whose marker does not say which "
                         "command wrote it; pass --force to replace it, or give a new or empty folder")
    this = "a run" if run else f"meshprep {wanted}"
    that = "a meshprep run" if found == "run" else ("a stage of a meshprep run" if found == "a run's stage"
                                                    else f"meshprep {found}")
    raise InputError(f"{path} ({what}) was written by {that}; {this} replaces only a folder it wrote itself — "
                     "give another folder, or remove that one yourself if it is no longer needed")


def write_marker(folder, run=False, owner=None):
    """Mark ``folder`` as meshprep's (``owner``: the command that wrote it; fixed content)."""
    if run:
        (Path(folder) / RUN_MARKER).write_text(MARKER_TEXT)
    else:
        (Path(folder) / MARKER).write_text(marker_text(owner))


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
            who = _holder_words(_parse(fh.read()))
            fh.close()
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


def _holder_words(holder):
    """A lock's holder (:func:`_parse`'s dict, or None) in words."""
    return f"pid {holder['pid']} on {holder['host']}, since {holder['since']}" if holder else "another process"


def _parse(text):
    try:
        d = json.loads(text)
        return d if isinstance(d, dict) and "pid" in d else None
    except ValueError:
        return None
