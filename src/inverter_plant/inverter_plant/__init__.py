"""Simulated single-phase inverter plants (L, LCL, LC grid-forming) and their ROS 2 node."""

# Before anything imports numpy (OpenBLAS reads its thread count when it loads).
from inverter_plant.blas_threads import single_threaded_blas

single_threaded_blas()
