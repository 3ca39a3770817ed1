"""sky's probes as tasks on an executor (a Dask cluster, :mod:`meshprep.infra.cluster`): a task
a probe — the file's bytes in (a worker writes them to a temporary file of its own and reads it as
the client would), its SH and sun out.
"""

import os
import tempfile
import time

from meshprep.formats.probes import read_probe
from meshprep.infra.errors import InputError
from meshprep.infra.executors import task_report
from meshprep.sky.encode import encode_probe


def _probe_task(name, data, mapping, order):
    """One probe on a worker: its file's bytes written to the worker's own temporary file (the
    workers need not see the client's paths), read and encoded; an error names the client's
    file. Returns (image shape, encoding, seconds)."""
    t = time.perf_counter()
    suffix = os.path.splitext(name)[1]
    fd, tmp = tempfile.mkstemp(suffix=suffix, prefix="meshprep-probe-")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        try:
            image = read_probe(tmp)
        except InputError as exc:
            raise InputError(str(exc).replace(tmp, name)) from None
        shape = image.shape
        enc = encode_probe(image, mapping, order)
    finally:
        os.unlink(tmp)
    return shape, enc, time.perf_counter() - t


def probe_encodings(cluster, paths, mapping, order, progress=None):
    """:func:`meshprep.sky.encode.encode_probe` of each probe file on ``cluster``, a task a
    probe (its bytes in, its SH and sun out): [(image shape, encoding)] in the files' order,
    and the cluster's figures."""
    t0 = time.perf_counter()
    futures, sent = [], 0
    for path in paths:
        try:
            data = open(path, "rb").read()
        except OSError as exc:
            raise InputError(f"{path}: cannot read the probe ({exc.strerror or exc})") from None
        sent += len(data)
        futures.append(cluster.submit(_probe_task, str(path), data, mapping, order))
    results = cluster.gather(futures, progress)
    received = sum(enc["sh"].nbytes + 256 for _, enc, _ in results)
    return [(shape, enc) for shape, enc, _ in results], task_report(
        cluster, len(paths), 0, sent, received, [s for _, _, s in results], time.perf_counter() - t0)
