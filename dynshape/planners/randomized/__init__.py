"""The paper's randomized planner (Sec. III): postures at the path points, then a cubic spline.

Phase 1 (Sec. III-A), initial posture at path point 0, for each IK branch of the solved joints:

1. global step: the free joint(s) drawn uniformly in ``global_range_deg`` (default: their
   position limits, at most one turn); the solved joints by IK on the branch;
2. local step: the free joints moved by ``{-eps, 0, +eps}`` with ``eps = eps_factor * q``
   (paper: ``eps_theta = q / 25`` deg), ``q`` the deviation angle of the posture the step is
   taken around; IK for the solved joints seeded from that posture (same branch, continuous);
3. deviation angle ``q = angle(u_max, u_t)`` of each posture (``u_max`` of the output
   controllability matrix N, ``u_t`` the path tangent); if the smallest beats the best so far,
   it becomes the candidate and the local search continues around it, otherwise back to step 1;
4. stop when ``q < epsilon_deg`` (paper: 0.001 deg);
5. give up after ``i_max`` iterations (a global draw whose IK fails also counts as one).

Each branch gets ``phase1_candidates`` searches; among the converged postures the one with the
largest condition number is kept (paper: "choose the arm posture which has the largest condition
number"). A branch is a key of signs (:func:`dynshape.model.redundancy.branch_key`): ``det J_s``
of the solved joints (the paper's elbow up / down of a 2R remainder), and for a 3-joint
positioning remainder the elbow factor (up to four shoulder x elbow solutions); there the
branches searched are those :func:`~dynshape.model.redundancy.ik_branches` finds at a few draws of the free joints.

Phase 2 (Sec. III-B), points k = 1..K-1: the same search, the global step drawing
``theta_1,k = theta_1,k-1 + U(-dtheta_max, +dtheta_max)`` and IK seeded from point k-1's posture
(the same branch, never a 2 pi jump); ``dtheta_max``: each free joint's velocity limit times the
time between the points (option ``dtheta_max_deg``). ``candidates`` searches per point, the
converged one with the largest condition number kept. Option ``bound_joint_steps`` (default on,
an addition to the paper): no joint may move further from point k-1's posture than its velocity
limit times that time (with r > 1 the search could walk along the aligned set out of reach).

Redundancy r > 1: the r free joints are the search coordinates (2r + 1 local moves), IK solves
the rest (square Newton). Which are free: ``free_joints``, else
:func:`dynshape.model.free_joints.choose_free_joints` (the paper's first r where the others'
Jacobian is well conditioned, else the best-conditioned subset: on a 6-7 joint arm the first r
would leave the wrist to place the tool). Joints beyond one turn (UR: +-2 pi) are drawn over one
turn and solved modulo 2 pi nearest the posture they continue.

Phase 3 (Sec. III-C, :mod:`~dynshape.planners.randomized.spline`): a clamped cubic spline in joint
space through the knots at the times ``problem.point_times()`` of the time law, zero end velocity;
RNEA torques, torque, velocity and position limits on the 1 ms grid. It leaves the path between
the points (``path_error_max_m``).

**Held tool axis** (``problem.orientation``: a torch held down, its roll free): m + 2 equations,
so m + 2 joints are solved (:class:`dynshape.model.free_joints.AxisEquations`, every solution
screened against the reversed axis) and r = n - m - 2 are free, chosen and branch-keyed on the
augmented Jacobian; the measure stays on the position's m rows (the sensitivity output is the
tool position). An axis following a seam's turning normals solves the equations of the normal
at each target (:mod:`dynshape.planners.randomized.following`). A cone (``tolerance_deg > 0``)
is held as an equality at its axis (it is then met, its freedom unused). Phase 3 keeps the axis between the points too: on a 5 ms grid the
postures that hold the task (tool on the path under the time law, axis along) nearest the
paper's spline (:func:`dynshape.model.redundancy.held_motion`), joined by a cubic spline
(the paper's spline alone tilts the axis between the knots); ``claims_path`` is then true.

**Least deviation.** u_max's direction has m - 1 angles: exact alignment needs r >= m - 1. With
fewer (UR5 with the torch axis held: r = 1 on a 3-D task) the deviation generically cannot vanish
and the planner looks for the least deviation on the self-motion instead: phase-1 searches stop
when the deviation stops improving (0.1 % within ``_STALL_WINDOW`` iterations) and are polished
to a local minimum along the self-motion, as are the full-IK postures that gave the branches;
phase 2 follows each such minimum along the path (:mod:`dynshape.planners.randomized.walk`)
and the chain whose largest deviation is least is kept. ``SOLVED`` when every point reached its
local minimum and the limits hold, the status saying "least deviation on the self-motion" with
the figures. With r >= m - 1 the paper's search runs unchanged; on spatial tasks a point that
misses ``epsilon`` is then aligned by Gauss-Newton along the self-motion (else polished) and,
k >= 1, point k-1's posture followed too, the better kept; points before a chain's first converged
one are searched again backwards from it (:mod:`~dynshape.planners.randomized.walk`); if a
point still misses, the aligned postures a scan finds at each point missed
(:func:`~dynshape.planners.randomized.aligned_scan.scan_aligned`: also where the self-motion folds over
the free joints, out of their random draws' reach) are followed along their curves both ways, then
phase 2 also runs from phase 1's other searches (an aligned curve can end at a joint limit); the
chain missing fewest points kept. ``NOT_CONVERGED`` names the points missed, their best deviation
and the joint limits holding them back (planar tasks: the paper's search, bit for bit).

The measure: :class:`dynshape.measure.numeric.PostureMeasure` (one SVD per posture); with gravity
the knots' figures are recomputed by :func:`dynshape.measure.numeric.sensitivity` (the post-check's
reference: its rounding grows with the condition number).

The package, by part of the method:

* :mod:`~dynshape.planners.randomized.planner`: :func:`plan_randomized`, the phases in turn and
  the plan's status;
* :mod:`~dynshape.planners.randomized.options`: the options resolved against the robot;
* :mod:`~dynshape.planners.randomized.point_search`: the search at one path point (steps 1-5) and
  its moves along the self-motion (alignment, polish);
* :mod:`~dynshape.planners.randomized.branches`: the IK branches at a point and the global step's
  draws on one;
* :mod:`~dynshape.planners.randomized.initial`: phase 1, the searches at point 0 and the starts
  they give;
* :mod:`~dynshape.planners.randomized.aligned_scan`: the aligned postures a scan finds at a point;
* :mod:`~dynshape.planners.randomized.walk`: phase 2, the walk along the path and the best chain;
* :mod:`~dynshape.planners.randomized.spline`: phase 3, the knots and the spline through them.
"""

from dynshape.planners.randomized.planner import plan_randomized
from dynshape.planners.randomized.point_search import SEARCH_DEADLINE

__all__ = ["plan_randomized", "SEARCH_DEADLINE"]
