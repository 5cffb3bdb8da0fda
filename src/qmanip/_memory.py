"""How much memory a request needs and how much this process may still take, checked before a
large allocation (a Problem file's arrays, a generated domain), so that a request too large gets
a clear error naming its size instead of a ``MemoryError`` traceback or the kernel's OOM killer."""

from __future__ import annotations

import resource


def available_bytes() -> int | None:
    """The memory this process may still allocate: the system's available memory (Linux
    ``MemAvailable``) or, when smaller, what an address-space limit (``ulimit -v``) leaves above the
    current size; None where neither can be read."""
    free = None
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    free = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        pass
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft != resource.RLIM_INFINITY:
        used = 0
        try:
            with open("/proc/self/statm") as fh:
                used = int(fh.read().split()[0]) * resource.getpagesize()
        except (OSError, ValueError, IndexError):
            pass
        left = max(soft - used, 0)
        free = left if free is None else min(free, left)
    return free


def gib(n: float) -> str:
    """``n`` bytes in MiB, GiB or TiB."""
    for unit, size in (("TiB", 2**40), ("GiB", 2**30)):
        if n >= size / 4:
            return f"{n / size:.3g} {unit}"
    return f"{n / 2**20:.3g} MiB"


def problem_bytes(S: int, A: int, K: int, n: int) -> int:
    """The bytes of a Problem's arrays: int64 successors, float64 probabilities and ``n`` rewards per
    slot, the bool lite model, and the per-state terminal and start arrays."""
    return S * A * K * (8 + 8 + 8 * n + 1) + S * 9


def require(nbytes: int, what: str, error=MemoryError) -> None:
    """Raise ``error`` naming ``what`` and both sizes when ``nbytes`` is more than is available."""
    free = available_bytes()
    if free is not None and nbytes > free:
        raise error(f"{what} needs {gib(nbytes)}, more than the {gib(free)} of memory available")
