"""H-infinity, ICOV and PI controllers for inverters: the synthesis core and its ROS 2 node."""

# Before anything imports numpy (OpenBLAS reads its thread count when it loads).
from inverter_plant.blas_threads import single_threaded_blas

single_threaded_blas()
