"""numba kernels of the batch models and the policy: cached on disk where possible, compiled once per signature.

Each kernel loops over the rows of the batch and applies the same scalar operations, in the same
order, to every row (no fastmath, no cross-row reductions), so a batch of one gives bit-identical
results to a row of a larger batch.

Caching: numba writes compiled kernels to the first writable one of NUMBA_CACHE_DIR, the
package's ``__pycache__`` and the user-wide cache (``~/.cache/numba``); a cache entry is keyed
by the source file's content (each kernel and the helpers it calls live in one file, so an
edit there invalidates them), so a fresh clone or a read-only install just compiles once more.
If no cache directory is writable the kernels are compiled in memory at each process start.
The first compile of a model's kernels in a process (a few seconds) is announced on stderr once.
"""
from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numba
from numba.core import event

#: signature parts: 2-D float64 input of any layout, fresh C-contiguous outputs, parameters
F2 = "float64[:, :]"
F2C = "float64[:, ::1]"
F1C = "float64[::1]"
B1C = "boolean[::1]"


def kernel(fn: Callable) -> Callable:
    """``fn`` compiled in nopython mode and cached on disk when a cache directory is writable."""
    try:
        return numba.njit(cache=True)(fn)
    except RuntimeError:  # numba: "cannot cache function ...: no locator available for file"
        return numba.njit(cache=False)(fn)


class _FirstCompileNotice(event.Listener):
    """Prints one line on stderr when the first real compile (a cache miss) of a group starts."""

    def __init__(self, label: str, cache_path: str) -> None:
        self.label = label
        self.cache_path = cache_path
        self.said = False

    def on_start(self, ev: event.Event) -> None:
        """Announce the group's first compile (once)."""
        if not self.said:
            self.said = True
            where = (f"cached afterwards in {self.cache_path}" if self.cache_path
                     else "no writable cache directory: compiled again in every process")
            print(f"mcem_ros: compiling the {self.label} kernels (first use, a few seconds; "
                  f"{where})", file=sys.stderr, flush=True)

    def on_end(self, ev: event.Event) -> None:
        """Nothing to do when a compile ends."""


_READY: dict[str, float] = {}  #: group label -> seconds its compile or cache load took


def ensure_compiled(label: str, specs: Sequence[tuple[Callable, str]]) -> None:
    """Compile (or load from the disk cache) each (kernel, signature) of group ``label`` once.

    Afterwards each kernel accepts only its signature: other argument types raise TypeError
    (the models then convert and check their inputs) instead of compiling again mid-run.
    """
    if label in _READY:
        return
    t0 = time.perf_counter()
    # numba ships no type information for its dispatchers: their methods are reached through Any
    first: Any = specs[0][0]
    if not hasattr(first, "compile"):  # NUMBA_DISABLE_JIT=1: plain Python functions
        _READY[label] = 0.0
        return
    notice = _FirstCompileNotice(label, first.stats.cache_path or "")
    with event.install_listener("numba:compile", notice):
        for fn, sig in specs:
            disp: Any = fn
            disp.compile(sig)
            disp.disable_compile()
    _READY[label] = time.perf_counter() - t0


def compile_seconds() -> dict[str, float]:
    """Seconds each group took to compile or load, in this process (for benchmarks)."""
    return dict(_READY)
