"""Figures: the paper's (Figs. 3-10), planner comparisons and weight sweeps; matplotlib, no pyplot.

``from dynshape.output import plot`` gives every figure function: ``plot.arm``, ``plot.loci``,
``plot.pareto``, ``plot.loci_3d``...
"""

from dynshape.output.plot.arm import arm, error_cloud, self_motion_sweep
from dynshape.output.plot.campaign import campaign_rms
from dynshape.output.plot.common import arm_points
from dynshape.output.plot.plan import joint_torque, joint_trajectory, knot_measures, loci, phase_postures, tool_x
from dynshape.output.plot.regime import error_histories, regime
from dynshape.output.plot.seam import along_seam
from dynshape.output.plot.space import cross_section, loci_3d, path_frame_errors
from dynshape.output.plot.sweep import joint_paths, pareto, pareto_panels, postures, trends

__all__ = ["arm", "arm_points", "self_motion_sweep", "error_cloud", "phase_postures", "joint_trajectory", "tool_x",
           "joint_torque", "loci", "knot_measures", "pareto", "pareto_panels", "trends", "postures", "joint_paths",
           "regime", "error_histories", "path_frame_errors", "loci_3d", "cross_section", "campaign_rms",
           "along_seam"]
