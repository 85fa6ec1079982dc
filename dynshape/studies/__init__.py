"""Studies built on plans and simulations: planner comparisons, weight sweeps, regimes, benchmarks.

The entry points are exported here: :func:`compare` (every planner on one problem, open or closed
loop), :func:`weight_sweep` with :func:`resimulate`, :func:`pareto_front` and :func:`records_table`
(the NLP's weights and the trade-offs between them), :func:`regime_study` (where shaping helps
under feedback) and the ``bench_*`` functions behind ``dynshape bench``. Campaigns of many runs are
:mod:`dynshape.studies.campaign`.
"""

from dynshape.studies.bench import bench_end_to_end, bench_kernels, bench_knots, bench_resolve, bench_symbolic
from dynshape.studies.comparison import ComparisonResult, compare
from dynshape.studies.pareto import pareto_front, records_table
from dynshape.studies.regime import RegimeStudy, equal_gains, regime_study
from dynshape.studies.sweep import WeightSweep, across_gain, log_weights, resimulate, weight_sweep

__all__ = [
    "ComparisonResult", "compare",
    "WeightSweep", "weight_sweep", "resimulate", "log_weights", "across_gain", "pareto_front", "records_table",
    "RegimeStudy", "regime_study", "equal_gains",
    "bench_knots", "bench_kernels", "bench_symbolic", "bench_end_to_end", "bench_resolve",
]
