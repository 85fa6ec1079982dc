"""Studies built on plans and simulations: planner comparisons, weight sweeps, benchmarks."""

from dynshape.studies.comparison import ComparisonResult, compare

__all__ = ["ComparisonResult", "compare"]
