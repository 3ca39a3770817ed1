"""Each fuzz case in a process of its own, with limits enforced while it runs.

A case that hangs, or that allocates gigabytes in C or C++ (a decoder's buffer, libOpenEXR,
trimesh's numpy arrays), must fail in seconds, not stall the test run or take the machine.
So the cases do not run in the test process: :class:`Sandbox` starts a small server once (a
plain Python process that imports the readers of ``test_fuzz`` and reads each one's seed file
once, so that every library is loaded before it forks), and for each case the server forks
a child that

- lowers its address-space limit (``RLIMIT_AS``) to what it had at the fork plus the case's
  memory bound: every allocation beyond it, native ones included, fails in the child (a
  ``MemoryError``, or a C++ ``bad_alloc`` that kills it), and
- runs the reader on the case's file and sends back what happened;

while the server waits at most the case's time bound and kills the child past it. The server
also measures the child's peak resident memory (``wait4``) above what it shared at the fork.

The server runs single-threaded (one BLAS thread, one numba thread) so that a fork never
copies a lock another thread holds.
"""

import json
import os
import select
import signal
import subprocess
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent


class Sandbox:
    """A server that runs :data:`test_fuzz.READERS` cases in forked, limited children.

    Parameters
    ----------
    memory_bound : bytes a case may add to its address space
    time_bound : seconds a case may take (wall clock)
    """

    def __init__(self, memory_bound, time_bound):
        self.memory_bound = int(memory_bound)
        self.time_bound = float(time_bound)
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
                   NUMBA_NUM_THREADS="1", PYTHONPATH=os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]))
        self.proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), str(self.memory_bound),
                                      str(self.time_bound)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, env=env, cwd=HERE)
        line = self.proc.stdout.readline()
        if line.strip() != "ready":
            self.close()
            raise RuntimeError(f"the fuzz sandbox did not start (it said {line!r}; its errors are above)")

    def run(self, reader, path):
        """Run reader ``reader`` (a key of READERS, or "manifest") on ``path`` in a child:
        a dict with ``outcome`` ("ok", "refused", "memory", "hang", "crash" or "error"),
        ``seconds``, ``peak_bytes`` (resident memory the child added) and, by outcome,
        ``message``, ``error`` or ``signal``."""
        self.proc.stdin.write(json.dumps({"reader": reader, "path": str(path)}) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the fuzz sandbox exited (status {self.proc.wait()}) on {path}")
        return json.loads(line)

    def close(self):
        if self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc.stdout.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# -- the server --------------------------------------------------------------------------------

def _status_kb(field):
    """A ``/proc/self/status`` field in kB (VmSize: the address space; VmRSS: resident)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise RuntimeError(f"/proc/self/status has no {field}")


def _send(out, result):
    """``result`` as JSON down the pipe ``out`` (every byte: a pipe takes a part at a time)."""
    data = json.dumps(result).encode()
    while data:
        data = data[os.write(out, data):]


def _child(call, path, limit, out):
    """In the forked child: limit the address space, run the reader, write the result."""
    import resource

    from meshprep.infra.errors import InputError

    try:
        os.setpgid(0, 0)  # its own process group: a kill at the deadline reaches what it started too
        hard = resource.getrlimit(resource.RLIMIT_AS)[1]
        limit = limit if hard == resource.RLIM_INFINITY else min(limit, hard)
        resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
        try:
            call(Path(path))
            result = {"outcome": "ok"}
        except InputError as exc:
            result = {"outcome": "refused", "message": str(exc)}
        except MemoryError:
            result = {"outcome": "memory"}
        except BaseException as exc:  # noqa: BLE001 - every other outcome is reported as a failure
            result = {"outcome": "error", "error": f"{type(exc).__name__}: {exc}",
                      "traceback": traceback.format_exc(limit=-8)}
        _send(out, result)
    except BaseException as exc:  # noqa: BLE001 - the limits could not be set: said, not a crash
        _send(out, {"outcome": "error", "error": f"sandbox setup: {type(exc).__name__}: {exc}", "traceback": ""})
    finally:
        os._exit(0)


def _case(readers, request, memory_bound, time_bound):
    name = request["reader"]
    call = readers[name]
    limit = _status_kb("VmSize") * 1024 + memory_bound
    shared = _status_kb("VmRSS") * 1024
    r, w = os.pipe()
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        _child(call, request["path"], limit, w)
    os.close(w)
    chunks, hung = [], False
    deadline = t0 + time_bound
    while True:
        left = deadline - time.monotonic()
        if left <= 0 and not select.select([r], [], [], 0)[0]:  # nothing more to read: it is still running
            hung = True
            try:
                os.killpg(pid, signal.SIGKILL)
            except ProcessLookupError:  # its group is gone (it exited): the pipe closes next
                os.kill(pid, signal.SIGKILL)
            break
        if select.select([r], [], [], max(left, 0))[0]:
            data = os.read(r, 1 << 16)
            if not data:
                break
            chunks.append(data)
    os.close(r)
    _, status, usage = os.wait4(pid, 0)
    seconds = time.monotonic() - t0
    if hung:
        result = {"outcome": "hang"}
    elif os.WIFSIGNALED(status):
        result = {"outcome": "crash", "signal": signal.Signals(os.WTERMSIG(status)).name}
    elif not chunks:
        result = {"outcome": "crash", "signal": None, "status": os.WEXITSTATUS(status)}
    else:
        result = json.loads(b"".join(chunks))
    result["seconds"] = seconds
    result["peak_bytes"] = max(0, usage.ru_maxrss * 1024 - shared)
    return result


def serve(memory_bound, time_bound):
    # the answers go on the standard output the test reads; whatever a library prints (from C,
    # in a child) goes to the standard error instead
    answers = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    import test_fuzz

    readers = {name: call for name, (_, _, call) in test_fuzz.READERS.items()}
    readers["manifest"] = test_fuzz._read_manifest
    readers.update(test_fuzz.MISBEHAVING)
    # every reader once on its own seed, here: the libraries each imports lazily are loaded
    # before the first fork, and the children inherit them
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        for name, (suffix, _, call) in test_fuzz.READERS.items():
            path = Path(folder) / f"seed{suffix}"
            path.write_bytes(test_fuzz.seed_bytes(name))
            call(path)
    import meshprep.formats.manifest  # noqa: F401 - loaded before forking

    print("ready", file=answers, flush=True)
    for line in sys.stdin:
        if line.strip():
            print(json.dumps(_case(readers, json.loads(line), memory_bound, time_bound)), file=answers, flush=True)


if __name__ == "__main__":
    serve(int(sys.argv[1]), float(sys.argv[2]))
