"""The bandwidth study: how the inner/outer bandwidths of the H-infinity controller follow the
weights and gamma, how small their ratio can be, and what makes the ICOV structure appear.

The paper (sections "Relationship between bandwidths" and "Observations from the Table II")
leaves three questions open: how the bandwidths of the synthesized controller relate to the
weighting functions, how they relate to gamma, and what in the synthesis forces the inner
current / outer voltage (ICOV) structure. It also promises a numerical method: the smallest
ratio ``omega_i / omega_v`` whose controller still works. This module answers them by
measurement:

- **Sweeps** of the grid-forming weights (the pole of ``Wd``, the gain and the corner of ``Wu``,
  the gain of ``Ws``, which sets its crossover), each point synthesized with a verified gamma
  and read as an ICOV loop (:mod:`hinf_controller.icov`), checked for continuous stability and
  for discrete stability at the control rate with the computation delay, and run through the
  paper's Table I experiment (:func:`scenario_runner.closed_loop.simulate`). A point that fails
  is recorded with its reason; the sweep goes on.
- **Bisection** along a weight parameter for the boundary of the designs that work as
  sampled: discrete loop with the delay stable, tracking within two grid cycles after every
  step, load-current disturbance within the spec (:class:`Spec`).
- **The classical ICOV loop** (:func:`hinf_controller.classical.classical_icov`) designed
  directly at ratios 1.5 to 20, on the same plant, rate and delay.
- **Direct discrete-time synthesis** (:mod:`hinf_controller.discrete_synthesis`, SB10DD) on a
  discrete generalized plant that contains the zero-order hold, the discretized weights and the
  computation delay, compared with the continuous design discretized afterwards.
- The paper's formulation (``u := v_inv - v``) beside the physical one (``u = v_inv``).

Points run on dask.distributed (:class:`StudyRunner` on :class:`scenario_runner.sweep.Sweep`:
a local cluster of one worker per core, or a running cluster by its scheduler's address; each
point killable on a time limit), seeded with the gamma of their neighbour along the sweep, and
cached on disk (:mod:`scenario_runner.point_cache`). The command ``bandwidth_study`` writes the data
(CSV/JSON), figures and ``study.md`` with the answers.

The package, one module per concept: :mod:`.points` (the weights as parameters, a point),
:mod:`.evaluation` (one point), :mod:`.runner` (many points on the sweep engine, with the cache
of :mod:`scenario_runner.point_cache`), :mod:`.boundaries` (bisection, the smallest working
ratio), :mod:`.plan` (which lines are swept), :mod:`.run` (the whole study), :mod:`.verdicts`
(what "works" means), :mod:`.data`, :mod:`.figures` and :mod:`.markdown` (the output; its prose
in :mod:`.answers`, :mod:`.findings` and :mod:`.text`, each statement picked by a rule of
:mod:`.rules`), and :mod:`.command` (``bandwidth_study``).
"""

from scenario_runner.study.boundaries import bisect_threshold, refine_boundary, smallest_ratio
from scenario_runner.study.command import main
from scenario_runner.study.data import write_data
from scenario_runner.study.evaluation import evaluate_point, icov_reading, run_fields
from scenario_runner.study.figures import write_figures
from scenario_runner.study.markdown import study_markdown
from scenario_runner.study.plan import (
    StudyPlan,
    classical_lines,
    map_lines,
    structure_points,
    weight_lines,
)
from scenario_runner.study.points import (
    CHUNK_SIZE,
    DEFAULT_EXPERIMENT,
    METHODS,
    PARAMETERS,
    WeightParameters,
    cache_identity,
    make_point,
    point_like,
)
from scenario_runner.study.run import StudyResult, run_study
from scenario_runner.study.runner import StudyRunner
from scenario_runner.study.verdicts import Spec, acceptable, stable_as_sampled, works

__all__ = [
    "CHUNK_SIZE",
    "DEFAULT_EXPERIMENT",
    "METHODS",
    "PARAMETERS",
    "Spec",
    "StudyPlan",
    "StudyResult",
    "StudyRunner",
    "WeightParameters",
    "acceptable",
    "bisect_threshold",
    "cache_identity",
    "classical_lines",
    "evaluate_point",
    "icov_reading",
    "main",
    "make_point",
    "map_lines",
    "point_like",
    "refine_boundary",
    "run_fields",
    "run_study",
    "smallest_ratio",
    "stable_as_sampled",
    "structure_points",
    "study_markdown",
    "weight_lines",
    "works",
    "write_data",
    "write_figures",
]
