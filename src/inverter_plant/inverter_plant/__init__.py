"""Simulated single-phase inverter plants (L, LCL, LC grid-forming) and their ROS 2 node."""

import os

# Before numpy loads OpenBLAS: the matrices here are small, and a multi-threaded BLAS makes
# SLICOT calls slower, not faster (benchmarks/bench_plant_step.py prints both).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
