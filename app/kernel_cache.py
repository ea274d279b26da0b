"""Whether the filter's compiled (numba) kernels still have to be compiled on this machine.

The kernels (:mod:`filters.kernels`, :mod:`filters.covariance_kernels`, :mod:`filters.small`, ...) are
compiled on first use and cached on disk (``cache=True``); the first replay on a machine therefore spends
a while compiling with nothing else to show. :func:`kernels_need_compiling` lets the commands say so
beforehand. It reads numba's cache index of each kernel (a small pickle; no compilation), which numba
itself treats as stale when the source file changed. It relies on numba internals, so any surprise means
"unknown" (``False``).
"""

from __future__ import annotations

import logging

log = logging.getLogger(__name__)

#: Compiled functions every run calls (the IMU block's mechanization and covariance, the health
#: check): cached once any replay has run. Functions only some configurations call (the wheel-epoch
#: kernels, say) may stay uncompiled for good, so they do not count.
EVERY_RUN_KERNELS = ("filters.covariance_kernels.predict_block", "filters.kernels.healthy")


def kernels_need_compiling() -> bool:
    """``True`` if a kernel of :data:`EVERY_RUN_KERNELS` has no valid entry in numba's on-disk cache."""
    try:
        import importlib

        from numba.core.registry import CPUDispatcher

        for path in EVERY_RUN_KERNELS:
            module, _, name = path.rpartition(".")
            obj = getattr(importlib.import_module(module), name, None)
            if isinstance(obj, CPUDispatcher) and obj._cache is not None:
                if not obj._cache._cache_file._load_index():
                    return True
    except Exception:  # numba internals moved: say nothing rather than fail a replay
        log.debug("cannot read numba's cache index", exc_info=True)
    return False


def announce_compile() -> None:
    """Log one line when the kernels will be compiled (the first replay on a machine)."""
    if kernels_need_compiling():
        log.info("compiling the filter kernels once (~10-30 s on a 2-core machine; cached for later runs)")
