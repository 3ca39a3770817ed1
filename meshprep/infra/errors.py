"""Error types shared by every stage.

``InputError`` means the user gave us something wrong (a file, a manifest, an argument):
the command line prints its message on one line and exits with status 2. Any other
exception is an internal failure (status 1).
"""


class InputError(ValueError):
    """Bad input: the message says what was wrong with which input and how to fix it."""


class ManifestError(InputError):
    """A scene manifest (``scene.toml``) is invalid; the message names the key."""

    def __init__(self, path, key, reason):
        self.path = str(path)
        self.key = key
        self.reason = reason
        where = f"{self.path}: " if path else ""
        super().__init__(f"{where}[{key}] {reason}" if key else f"{where}{reason}")


class WriteError(InputError):
    """An output could not be written (a full disk, a file-size limit, a permission): the
    message names the path and the system's reason; the previous file, if any, is intact."""


class MeshError(InputError):
    """A mesh file could not be read or holds invalid data."""


def require_files(folder, names, made_by):
    """The paths of ``names`` in ``folder``, or an :class:`InputError` naming the first one
    missing and the command whose folder it should be (``made_by``, e.g. "meshprep bake")."""
    from pathlib import Path

    folder = Path(folder)
    paths = [folder / n for n in names]
    for p in paths:
        if not p.is_file():
            raise InputError(f"{folder}: no {p.name} — give the folder `{made_by}` wrote")
    return paths
