"""The paper's experiments: timelines, recording, reports, and the command that runs them."""

# Before anything imports numpy (OpenBLAS reads its thread count when it loads).
from inverter_plant.blas_threads import single_threaded_blas

single_threaded_blas()
