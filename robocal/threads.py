"""One BLAS/OpenMP thread per process: the one place that knows the environment variables.

robocal's dense problems are small (N × 24); on a shared 2-core machine multithreaded OpenBLAS is several times
slower than one thread (measured in app/launch.py and docs/benchmarks.md). The variables only take effect before
numpy is first imported, so entry points call :func:`limit_blas_threads` at the top, before their other imports
(this module imports nothing but ``os``). An explicit setting in the environment wins.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, MutableMapping

BLAS_THREAD_VARS: tuple[str, ...] = (
    "OPENBLAS_NUM_THREADS",
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)


def limit_blas_threads(n: int = 1, env: MutableMapping[str, str] | None = None) -> MutableMapping[str, str]:
    """Set every BLAS/OpenMP thread variable to ``n`` where it is not set yet, in ``env`` (default
    ``os.environ``, i.e. this process and its children); returns ``env``."""
    target: MutableMapping[str, str] = os.environ if env is None else env
    for var in BLAS_THREAD_VARS:
        target.setdefault(var, str(int(n)))
    return target


def blas_thread_env(n: int = 1, base: MutableMapping[str, str] | None = None) -> dict[str, str]:
    """A copy of ``base`` (default ``os.environ``) for a child process, with every thread variable forced to ``n``."""
    env = dict(os.environ if base is None else base)
    env.update({var: str(int(n)) for var in BLAS_THREAD_VARS})
    return env


@contextlib.contextmanager
def forced_blas_threads(n: int = 1) -> Iterator[None]:
    """Within the block ``os.environ`` forces ``n`` threads (for worker processes spawned inside); restored after."""
    saved = {k: os.environ.get(k) for k in BLAS_THREAD_VARS}
    os.environ.update({k: str(int(n)) for k in BLAS_THREAD_VARS})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
