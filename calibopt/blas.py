"""The BLAS under numpy and scipy held to one thread while calibopt's own numerics run.

calibopt's linear algebra is many small operations (QR of blocks of rows with 8-30 columns, 5 x 5
matrices) between calls into its compiled C; a BLAS thread per core wakes up for each and spins
against the compiled code and against the other workers of a Monte Carlo. Measured on 2 cores:
the fold of the rows' QR in one 10 Hz fit 64 ms with the default threads, 13 ms with one; 50 draws of
the realistic_leo campaign 25.7 s against 9.5 s. Parallelism is across fits (processes), not inside.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Iterator


@functools.cache
def _controller():
    import numpy  # noqa: F401  (the BLAS libraries must be loaded before they are looked for)
    import scipy.linalg  # noqa: F401
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """Within the block, every BLAS loaded by numpy and scipy uses one thread (the caller's settings after)."""
    with _controller().limit(limits=1, user_api="blas"):
        yield
