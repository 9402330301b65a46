"""One BLAS thread for the stack's processes (set before numpy loads OpenBLAS).

The matrices of the stack are small (tens of states): a multi-threaded BLAS only adds
contention, and on this project's 2-core machines it made SLICOT's SB10AD 10-50 times slower
under load (``benchmarks/bench_plant_step.py`` prints a synthesis with and without it).
OpenBLAS reads :data:`BLAS_THREADS_ENV` once, when it loads, so each package's ``__init__``
calls :func:`single_threaded_blas` before anything imports numpy; child processes (the guarded
computations, dask workers) inherit the environment.
"""

import os

#: The variable of OpenBLAS's thread count (numpy's and scipy's BLAS).
BLAS_THREADS_ENV = "OPENBLAS_NUM_THREADS"


def single_threaded_blas() -> None:
    """Set :data:`BLAS_THREADS_ENV` to 1 unless it holds a count.

    Set but empty counts as unset, as OpenBLAS reads it (a thread per core then): with it
    empty, a cold default command's robustness child took 8.4 s of CPU instead of 3.1 s.

    Examples
    --------
    >>> saved = os.environ.get(BLAS_THREADS_ENV)
    >>> os.environ[BLAS_THREADS_ENV] = ""
    >>> single_threaded_blas(); os.environ[BLAS_THREADS_ENV]
    '1'
    >>> os.environ[BLAS_THREADS_ENV] = saved or "1"
    """
    if not os.environ.get(BLAS_THREADS_ENV):
        os.environ[BLAS_THREADS_ENV] = "1"
