"""H-infinity, ICOV and PI controllers for inverters: the synthesis core and its ROS 2 node."""

import os

# Before numpy loads OpenBLAS: the matrices here are small, and a multi-threaded BLAS makes
# SLICOT calls slower, not faster (benchmarks/bench_plant_step.py prints both).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
