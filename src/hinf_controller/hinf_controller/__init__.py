"""H-infinity, ICOV and PI controllers for inverters: the synthesis core and its ROS 2 node."""

import os

# Before numpy loads OpenBLAS: the matrices here are small, and a multi-threaded BLAS made
# SLICOT calls 10-50x slower on this project's busy 2-core machines.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
