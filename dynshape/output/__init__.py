"""Output: atomic files (JSON, figures, whole directories), reports of solves and comparisons, figures.

``plot`` (:mod:`dynshape.output.plot`) is imported on demand: it pulls in matplotlib.
"""

from dynshape.output.files import AtomicOutputDir, save_figure, to_jsonable, write_json_atomic

__all__ = ["AtomicOutputDir", "save_figure", "to_jsonable", "write_json_atomic"]
