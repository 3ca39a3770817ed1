"""Limits that protect the machine: work whose memory would exceed what the machine has free
is refused before it starts, with the estimate, the limit and how to change either.

The limit is the memory available when the check runs (``MemAvailable`` of
``/proc/meminfo``, where there is one), or ``MESHPREP_MEMORY_GB`` when that is set (to run
on a machine whose free memory the process cannot see, or to stop a run earlier than the
kernel would). Ray budgets are streamed in batches (the cull sampler, the shadow rays) and
need no limit; what is held whole is checked: the interreflection matrix of the transfer
bake, a mesh as it is read, a window's pixel buffers (:func:`meshprep.infra.claims.check_pixels`).
"""

import os

from meshprep.infra.errors import InputError

GB = 2**30


def memory_limit():
    """Bytes a stage may hold: ``MESHPREP_MEMORY_GB``, else the memory available now (None
    where neither is known)."""
    text = os.environ.get("MESHPREP_MEMORY_GB")
    if text:
        try:
            value = float(text)
        except ValueError:
            raise InputError(f"MESHPREP_MEMORY_GB={text!r} is not a number of GB") from None
        if not value > 0:
            raise InputError(f"MESHPREP_MEMORY_GB={text!r} must be above 0")
        return int(value * GB)
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _size(n):
    return f"{n / GB:.1f} GB" if n >= GB / 10 else f"{n / 2**20:.0f} MB"


def check_memory(need, what, advice):
    """Refuse ``what`` (a phrase: "--transfer-rays 4096 on 92,000 vertices") when its
    estimated ``need`` [bytes] exceeds :func:`memory_limit`; ``advice`` says how to need less."""
    limit = memory_limit()
    if limit is not None and need > limit:
        source = "MESHPREP_MEMORY_GB" if os.environ.get("MESHPREP_MEMORY_GB") else "free on this machine"
        raise InputError(f"{what} needs about {_size(need)}, more than the {_size(limit)} {source}; "
                         f"{advice}, or set MESHPREP_MEMORY_GB to raise the limit")
