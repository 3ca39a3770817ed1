"""The peak resident memory of a piece of work, for the stages' reports.

The operating system keeps only the process's all-time peak (``ru_maxrss``), which says
nothing about a stage that runs after a larger one; :class:`PeakMemory` samples the resident
set size (``/proc/self/statm``, Linux) on a background thread while the work runs and keeps
its largest value. Where that file does not exist it falls back to the all-time peak.
"""

import os
import resource
import threading

#: seconds between samples (a peak shorter than this can be missed)
INTERVAL_S = 0.05


def resident_bytes():
    """int: the process's resident set size now [bytes], or None where it cannot be read."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return None


def peak_bytes_so_far():
    """int: the process's all-time peak resident set size [bytes] (``ru_maxrss``, KiB on Linux)."""
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


class PeakMemory:
    """``with PeakMemory() as peak: ...`` then ``peak.mb``: the largest resident set size
    [MB] seen while the block ran."""

    def __init__(self, interval=INTERVAL_S):
        self.interval = interval
        self.peak = 0
        self._stop = threading.Event()
        self._thread = None

    def _watch(self):
        while not self._stop.wait(self.interval):
            now = resident_bytes()
            if now is not None and now > self.peak:
                self.peak = now

    def __enter__(self):
        now = resident_bytes()
        if now is None:
            self.peak = None
            return self
        self.peak = now
        self._thread = threading.Thread(target=self._watch, name="peak-memory", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            now = resident_bytes()
            if now is not None and now > self.peak:
                self.peak = now
        else:
            self.peak = peak_bytes_so_far()
        return False

    @property
    def mb(self):
        return round(self.peak / 1e6, 1) if self.peak is not None else None
