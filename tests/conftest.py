"""Test-wide settings: this file is imported before any test module imports numpy."""

import os

# Small matrices: a multi-threaded BLAS only adds contention (measured: SB10AD 10-50x slower
# on 2 busy cores). Must be set before numpy loads OpenBLAS.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
