"""Atomic output: write to a temporary sibling, then rename over the target.

A failed run leaves no half-written file: either the old file (or nothing) is there, or
the complete new one.
"""

import contextlib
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


@contextlib.contextmanager
def write_errors(path):
    """Turn an ``OSError`` raised while writing ``path`` into a
    :class:`~meshprep.infra.errors.WriteError` naming it and the reason (exit status 2, one line)."""
    from meshprep.infra.errors import WriteError

    try:
        yield
    except WriteError:
        raise
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise WriteError(f"{path}: could not be written ({reason}); nothing was replaced — free space or "
                         "choose another output path") from None


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; rename it to ``path`` if the block succeeds.

    Parameters
    ----------
    path : str or Path
        The final file name. Its folder is created if missing.
    """
    path = Path(path)
    with write_errors(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.close(fd)
    try:
        with write_errors(path):
            yield Path(tmp)
            _publish(tmp, path, 0o666)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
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
    with write_errors(path):
        path.parent.mkdir(parents=True, exist_ok=True)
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
        raise


@contextlib.contextmanager
def output_dir(path, overwrite=False):
    """:func:`atomic_dir` for a stage's output folder, marked as meshprep's
    (:data:`meshprep.infra.guard.MARKER`). An existing non-empty folder is replaced only when it
    holds that marker or with ``overwrite`` (``--force``); else it is bad input
    (:class:`~meshprep.infra.errors.InputError`), before any work."""
    from meshprep.infra.errors import InputError
    from meshprep.infra.guard import check_replaceable, write_marker

    check_replaceable(path, overwrite)
    target = atomic_dir(path, True)
    try:
        tmp = target.__enter__()
    except FileExistsError as exc:
        raise InputError(str(exc)) from None
    try:
        yield Path(tmp)
        write_marker(tmp)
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
