"""Atomic output: write to a temporary sibling, then rename over the target.

A failed run leaves no half-written file: either the old file (or nothing) is there, or
the complete new one.
"""

import contextlib
import errno
import os
import shutil
import tempfile
from pathlib import Path


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _publish(tmp, path, mode):
    """Give ``tmp`` the permissions a plainly created file or folder would have, then rename."""
    os.chmod(tmp, mode & ~_umask())
    os.replace(tmp, path)


#: what to do about a failed write, by its errno (the rest: choose another output path)
_ADVICE = {errno.ENOSPC: "free space on that disk or choose another output path",
           errno.EDQUOT: "free space within your disk quota or choose another output path",
           errno.EACCES: "check that folder's permissions or choose another output path",
           errno.EPERM: "check that folder's permissions or choose another output path",
           errno.EROFS: "that file system is read-only; choose another output path",
           errno.EFBIG: "the file is larger than this system lets a process write (ulimit -f); raise that limit "
                        "or choose a smaller output",
           errno.ENAMETOOLONG: "choose a shorter output path",
           errno.ENOTDIR: "a part of that path is a file, not a folder; choose another output path"}


def advice(exc):
    """What to do about the ``OSError`` ``exc`` of a write, in words."""
    return _ADVICE.get(getattr(exc, "errno", None), "choose another output path")


@contextlib.contextmanager
def write_errors(path, kept="nothing was replaced"):
    """Turn an ``OSError`` raised while writing ``path`` into a
    :class:`~meshprep.infra.errors.WriteError` naming it (the user's path, never a temporary
    one), the reason (the system's words for its errno), what was kept (``kept``) and what to
    do about it (exit status 2, one line)."""
    from meshprep.infra.errors import WriteError

    try:
        yield
    except WriteError:
        raise
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise WriteError(f"{path}: could not be written ({reason}); {kept} — {advice(exc)}") from None


def _make_parents(folder):
    """Create ``folder`` and its missing parents; returns those created, outermost first."""
    folder = Path(folder)
    missing = [p for p in [folder, *folder.parents] if not p.exists()][::-1]
    folder.mkdir(parents=True, exist_ok=True)
    return missing


def _remove_made(made):
    """Remove the folders :func:`_make_parents` created, if still empty (a failed write leaves
    no new folder behind)."""
    for p in reversed(made):
        with contextlib.suppress(OSError):
            p.rmdir()


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; rename it to ``path`` if the block succeeds.

    Parameters
    ----------
    path : str or Path
        The final file name. Its folder is created if missing (and removed again, if the
        write fails and it is still empty).
    """
    with atomic_paths([path]) as (tmp,):
        yield tmp


@contextlib.contextmanager
def atomic_paths(paths):
    """Yield temporary paths beside each of ``paths``; once the block succeeds they are all
    renamed into place, and if it fails none is: a file written with others (a mesh and its
    atlases and MTL) is replaced only with the whole set. The folders made for them are
    removed again on failure."""
    paths = [Path(p) for p in paths]
    tmps, made = [], []
    try:
        with write_errors(paths[0]):
            for p in paths:
                made += _make_parents(p.parent)
                fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
                os.close(fd)
                tmps.append(Path(tmp))
        with write_errors(paths[0], "nothing was replaced" if len(paths) == 1 else
                          f"none of its {len(paths)} files was replaced"):
            yield tmps
        done = 0
        for tmp, p in zip(tmps, paths):
            with write_errors(p, "nothing was replaced" if not done else
                              f"{done} of the {len(paths)} files written with it were replaced: "
                              f"{', '.join(q.name for q in paths[:done])}"):
                _publish(tmp, p, 0o666)
            done += 1
    except BaseException:
        for tmp in tmps:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        _remove_made(made)
        raise


def write_bytes(path, data):
    """Write ``data`` (bytes) to ``path`` atomically."""
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)


def write_text(path, text):
    """Write ``text`` (str, UTF-8) to ``path`` atomically."""
    write_bytes(path, text.encode("utf-8"))


@contextlib.contextmanager
def atomic_dir(path, overwrite=False):
    """Yield a temporary folder beside ``path``; it becomes ``path`` if the block succeeds.

    With ``overwrite``, an existing ``path`` is replaced only once the new folder is
    complete; without it, an existing non-empty ``path`` is an error before any work.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise FileExistsError(f"{path} exists and is not a folder")
    if path.exists() and any(path.iterdir()) and not overwrite:
        raise FileExistsError(f"{path} exists and is not empty (pass --force to replace it)")
    made = []
    with write_errors(path):
        made = _make_parents(path.parent)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        with write_errors(path):
            yield tmp
        if path.exists():
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            os.replace(path, old)
            _publish(tmp, path, 0o777)
            shutil.rmtree(old, ignore_errors=True)
        else:
            _publish(tmp, path, 0o777)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        _remove_made(made)
        raise


@contextlib.contextmanager
def output_dir(path, overwrite=False, owner=None):
    """:func:`atomic_dir` for a stage's output folder, marked as meshprep's
    (:data:`meshprep.infra.guard.MARKER`, naming ``owner``, the command writing it). An
    existing non-empty folder is replaced only when that command wrote it, or, holding no
    marker, with ``overwrite`` (``--force``); else it is bad input
    (:class:`~meshprep.infra.errors.InputError`), before any work
    (:func:`~meshprep.infra.guard.check_replaceable`)."""
    from meshprep.infra.errors import InputError
    from meshprep.infra.guard import check_replaceable, write_marker

    check_replaceable(path, overwrite, owner=owner)
    target = atomic_dir(path, True)
    try:
        tmp = target.__enter__()
    except FileExistsError as exc:
        raise InputError(str(exc)) from None
    try:
        yield Path(tmp)
        write_marker(tmp, owner=owner)
    except BaseException as exc:
        target.__exit__(type(exc), exc, exc.__traceback__)
        raise
    target.__exit__(None, None, None)


def write_npz(path, arrays):
    """Arrays to a compressed .npz (what ``numpy.load`` reads), atomically and byte for
    byte the same for the same arrays (fixed member timestamps, unlike ``savez``)."""
    import io
    import zipfile

    import numpy as np

    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, array in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asanyarray(array), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, buf.getvalue())
