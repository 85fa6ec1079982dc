"""Calibrate the inertial parameters of the paper's planar 3R arm and write its URDF.

The paper (Sec. II-C, Figs. 2-4) prints five numbers for its horizontal planar 3R arm
(l1 = l2 = l3 = 0.2 m) but no masses or inertias:

* the maxima over the joint range of the diagonal of the joint-space inertia matrix M,
  (1.880, 0.200, 0.024) kg m^2;
* the condition number sigma_max / sigma_min of J M^-1 (J the 2x3 planar position Jacobian
  of the tool): 5.76 at theta = (127.3, -73.9, -12.6) deg and 3.30 at (73.1, 43.9, -93.3) deg.

This script fits per-link mass m_i, centre of mass c_i on the link x-axis and rotational
inertia I_i about z at the centre of mass, within physically plausible bounds, with
``scipy.optimize.least_squares`` from a fixed set of starts. Every evaluation builds a
Pinocchio model from the URDF text that would be written, so the printed numbers are
those of the file itself.

The five numbers are not consistent with one another for any arm of this form (masses on
the link axes, non-negative inertias): with the three diagonals matched, the smallest
reachable condition number at the Fig. 3 posture is about 27, not 5.76. The fit therefore
has to trade targets. It matches the two condition numbers (the paper's sensitivity
results, and independent of the scale of M) as closely as possible and the diagonals in a
least-squares sense in units of a 2 % tolerance; the script prints the reached values and
a conflict check that shows what the best fit for either group alone gives.

Usage::

    python problems/calibrate_paper_3r.py [--out problems/robots/paper_3r.urdf]
"""

from __future__ import annotations

import argparse
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.optimize import least_squares, minimize

LINK_LENGTHS = np.array([0.2, 0.2, 0.2])
EFFORT_LIMITS = (70.0, 15.0, 15.0)  # N m, printed in the paper
# Not printed in the paper; plausible for direct-drive motors, faster towards the tip.
VELOCITY_LIMITS = (6.0, 8.0, 10.0)  # rad/s
# Joint 1 turns freely through the workspace; the elbows stop short of folding back on
# themselves. Both ranges contain every posture the paper shows (|theta_2,3| <= 93.3 deg).
LOWER_LIMITS = (-np.pi, -2.9, -2.9)
UPPER_LIMITS = (np.pi, 2.9, 2.9)

TARGET_DIAGONAL = np.array([1.880, 0.200, 0.024])  # kg m^2, max over the joint range
POSTURE_FIG3 = np.deg2rad([127.3, -73.9, -12.6])
POSTURE_FIG4 = np.deg2rad([73.1, 43.9, -93.3])
TARGET_CONDITION = np.array([5.76, 3.30])
TOOL_POINT = np.array([0.15, 0.45])  # both postures put the tool here (angles rounded)
TARGET_NAMES = ("max M11", "max M22", "max M33", "cond Fig.3", "cond Fig.4")

DEFAULT_OUT = Path(__file__).resolve().parent / "robots" / "paper_3r.urdf"


@dataclass(frozen=True)
class Bounds:
    """Box bounds on the fit variables and the envelope that bounds each link's inertia.

    Attributes
    ----------
    mass_lo, mass_hi : per-link mass bounds (kg).
    com_lo, com_hi : per-link bounds on c_i / l_i.
    rho_min : smallest radius of gyration about the COM (m); I_i >= m_i rho_min^2.
    envelope : half-width of the region the link's mass may occupy (m): x in
        [-envelope, l + envelope], |y| <= envelope (the joint housings).
    """

    mass_lo: tuple[float, float, float]
    mass_hi: tuple[float, float, float]
    com_lo: tuple[float, float, float]
    com_hi: tuple[float, float, float]
    rho_min: float
    envelope: float


# A direct-drive arm: link 1 carries the stator of motor 2 at its tip, link 2 that of
# motor 3, so both proximal links are heavy with their COM in the distal half. A
# rho_min of 4 cm is a solid cylinder of 11 cm diameter (a uniform 0.2 m rod has 5.8 cm):
# a link bridging two motor housings is not more compact; 6 cm housings bound the spread
# from above. The printed condition numbers ask for a light, compact link 1 (a heavy one
# makes joint 1 ineffective and raises the Fig. 3 condition number), so the fit ends on
# the lower bounds of link 1.
PLAUSIBLE = Bounds(
    mass_lo=(4.0, 1.0, 0.3),
    mass_hi=(40.0, 15.0, 6.0),
    com_lo=(0.5, 0.5, 0.0),
    com_hi=(1.0, 1.0, 1.0),
    rho_min=0.04,
    envelope=0.06,
)
# Only what physics demands (positive mass, COM on the link, I >= 0; the 0.5 m envelope
# is far looser than any fit needs): shows that the targets conflict whatever the
# plausibility bounds.
PHYSICAL = Bounds(
    mass_lo=(1e-3, 1e-3, 1e-3),
    mass_hi=(100.0, 100.0, 100.0),
    com_lo=(0.0, 0.0, 0.0),
    com_hi=(1.0, 1.0, 1.0),
    rho_min=0.0,
    envelope=0.5,
)

# Regularizer prior (only decides along directions the targets leave free).
PRIOR_MASS = np.array([15.0, 3.0, 0.8])
PRIOR_COM = np.array([0.8, 0.7, 0.5])
PRIOR_SPREAD = np.array([0.3, 0.3, 0.3])
PRIOR_WEIGHT = 1e-3

# Residual scales (diagonal relative, condition number absolute): an error of one scale
# unit costs 1. The calibration matches the condition numbers to the aim of 1e-4 and the
# diagonals in units of a 2 % tolerance; the conflict check also runs the reverse.
COND_FIRST = (0.02, 1e-4)
DIAG_FIRST = (1e-4, 1.0)


@dataclass(frozen=True)
class ArmParams:
    """Inertial parameters of the three links (SI units, COM on each link's x-axis)."""

    mass: np.ndarray
    com: np.ndarray
    izz: np.ndarray


def inertia_bounds(
    mass: np.ndarray, com: np.ndarray, bounds: Bounds
) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds on Izz about the COM.

    Parameters
    ----------
    mass, com : per-link mass and COM distance from the joint.
    bounds : the envelope and minimal radius of gyration.

    Returns
    -------
    lo, hi : arrays of shape (3,).
    """
    r = bounds.envelope
    lo = mass * bounds.rho_min**2
    # Largest second moment about the mean of a mass confined to [-r, l + r] x [-r, r]
    # with mean c: (c + r)(l + r - c) along x plus r^2 across.
    hi = mass * ((com + r) * (LINK_LENGTHS + r - com) + r**2)
    return lo, hi


def params_from_x(x: np.ndarray, bounds: Bounds) -> ArmParams:
    """Map fit variables (m_i, c_i/l_i, s_i) to link parameters.

    Izz is interpolated between its bounds with s_i in [0, 1], so box bounds on x keep
    every iterate physically consistent.
    """
    mass = np.asarray(x[0:3], dtype=float)
    com = np.asarray(x[3:6], dtype=float) * LINK_LENGTHS
    lo, hi = inertia_bounds(mass, com, bounds)
    return ArmParams(mass=mass, com=com, izz=lo + np.asarray(x[6:9]) * (hi - lo))


def _num(v: float) -> str:
    """Format a number for the URDF; 10 significant digits survive the fit's steps."""
    return f"{v:.10g}"


def urdf_text(params: ArmParams, reached: np.ndarray | None = None) -> str:
    """URDF of the arm with the given inertial parameters.

    Ixx and Iyy are not seen by planar motion; Iyy = Izz and Ixx = Izz / 2 correspond to
    positive second moments (3/4, 1/4, 1/4) Izz / m along (x, y, z), a link elongated
    along x, so the tensor is positive definite and meets the triangle inequalities.

    Parameters
    ----------
    params : link parameters.
    reached : optional (5,) values of the targets, quoted in the header comment only.
    """
    if reached is None:
        reached_lines = []
    else:
        reached_lines = [
            "  Reached: max diag (" + ", ".join(f"{v:.4f}" for v in reached[:3])
            + f") kg m^2, cond {reached[3]:.4f} and {reached[4]:.4f}.",
        ]
    lines = [
        '<?xml version="1.0"?>',
        "<!--",
        "  Generated by problems/calibrate_paper_3r.py; do not edit by hand, re-run it.",
        "  Planar 3R arm of the paper (Sec. II-C, Fig. 2), moving in a horizontal plane:",
        "  joint axes along z, gravity along -z does no work. l1 = l2 = l3 = 0.2 m.",
        "  Inertial parameters are fitted to the paper's printed numbers: max diagonal of M",
        "  over the joint limits (1.880, 0.200, 0.024) kg m^2, and cond(J M^-1) = 5.76 at",
        "  theta = (127.3, -73.9, -12.6) deg and 3.30 at (73.1, 43.9, -93.3) deg.",
        "  No arm of this form meets all five (see the script): the condition numbers are",
        "  matched, the diagonals only approximately.",
        *reached_lines,
        "  Effort limits 70/15/15 N m are the paper's; velocity limits 6/8/10 rad/s are not",
        "  printed and are plausible values for direct-drive motors.",
        "-->",
        '<robot name="paper_3r">',
        '  <link name="base_link"/>',
    ]
    parent = "base_link"
    joint_x = [0.0, LINK_LENGTHS[0], LINK_LENGTHS[1]]
    for i in range(3):
        m, c, izz = params.mass[i], params.com[i], params.izz[i]
        lines += [
            f'  <joint name="joint{i + 1}" type="revolute">',
            f'    <parent link="{parent}"/>',
            f'    <child link="link{i + 1}"/>',
            f'    <origin xyz="{_num(joint_x[i])} 0 0" rpy="0 0 0"/>',
            '    <axis xyz="0 0 1"/>',
            f'    <limit lower="{_num(LOWER_LIMITS[i])}" upper="{_num(UPPER_LIMITS[i])}"'
            f' effort="{_num(EFFORT_LIMITS[i])}" velocity="{_num(VELOCITY_LIMITS[i])}"/>',
            "  </joint>",
            f'  <link name="link{i + 1}">',
            "    <inertial>",
            f'      <origin xyz="{_num(c)} 0 0" rpy="0 0 0"/>',
            f'      <mass value="{_num(m)}"/>',
            f'      <inertia ixx="{_num(izz / 2)}" ixy="0" ixz="0" iyy="{_num(izz)}" iyz="0"'
            f' izz="{_num(izz)}"/>',
            "    </inertial>",
            "  </link>",
        ]
        parent = f"link{i + 1}"
    lines += [
        '  <joint name="tool_joint" type="fixed">',
        '    <parent link="link3"/>',
        '    <child link="tool"/>',
        f'    <origin xyz="{_num(LINK_LENGTHS[2])} 0 0" rpy="0 0 0"/>',
        "  </joint>",
        '  <link name="tool"/>',
        "</robot>",
        "",
    ]
    return "\n".join(lines)


class Arm:
    """A Pinocchio model of the arm with the quantities the targets need."""

    def __init__(self, model: pin.Model) -> None:
        self.model = model
        self.data = model.createData()
        self.tool = model.getFrameId("tool")

    @classmethod
    def from_params(cls, params: ArmParams) -> Arm:
        """Build from the URDF text that :func:`urdf_text` writes."""
        return cls(pin.buildModelFromXML(urdf_text(params)))

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia matrix M(q), symmetrized (crba fills the upper triangle)."""
        m = pin.crba(self.model, self.data, np.asarray(q, dtype=float))
        return np.triu(m) + np.triu(m, 1).T

    def jacobian_xy(self, q: np.ndarray) -> np.ndarray:
        """2x3 Jacobian of the tool position in the plane (world-aligned axes)."""
        jac = pin.computeFrameJacobian(
            self.model, self.data, np.asarray(q, dtype=float), self.tool,
            pin.LOCAL_WORLD_ALIGNED,
        )
        return jac[:2, :]

    def tool_xy(self, q: np.ndarray) -> np.ndarray:
        """Tool position (x, y)."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return self.data.oMf[self.tool].translation[:2].copy()

    def condition_number(self, q: np.ndarray) -> float:
        """sigma_max / sigma_min of J M^-1 (= that of the output controllability matrix)."""
        jm = np.linalg.solve(self.mass_matrix(q), self.jacobian_xy(q).T).T  # M symmetric
        s = np.linalg.svd(jm, compute_uv=False)
        return float(s[0] / s[-1])

    def max_diagonal_straight(self) -> np.ndarray:
        """Max diagonal of M over the limits, taken at the straight arm.

        With the COMs on the link axes at c_i >= 0, M11 = a + 2 b2 cos q2 + 2 b3 cos q3
        + 2 b23 cos(q2 + q3) and M22 = a' + 2 b3 cos q3 with b's >= 0, and M33 is
        constant, so all three peak at q2 = q3 = 0, which the limits contain.
        """
        return np.diag(self.mass_matrix(np.zeros(3))).copy()

    def max_diagonal_search(self, n_grid: int = 117) -> tuple[np.ndarray, float]:
        """Max diagonal of M over the joint limits by a dense grid and local refinement.

        M does not depend on q1, so M11 is searched over (q2, q3), M22 over q3 and M33
        is checked to be constant along the same grid.

        Returns
        -------
        maxima : (3,) maxima of M11, M22, M33.
        spread33 : peak-to-peak variation of M33 over the grid (should be ~0).
        """
        lo, hi = np.array(LOWER_LIMITS), np.array(UPPER_LIMITS)
        g2 = np.linspace(lo[1], hi[1], n_grid)
        g3 = np.linspace(lo[2], hi[2], n_grid)
        d = np.array([[np.diag(self.mass_matrix([0.0, a, b])) for b in g3] for a in g2])
        maxima = np.empty(3)
        bnds = [(lo[1], hi[1]), (lo[2], hi[2])]

        def neg_m11(z: np.ndarray) -> float:
            return -self.mass_matrix([0.0, z[0], z[1]])[0, 0]

        i, j = np.unravel_index(np.argmax(d[:, :, 0]), d.shape[:2])
        res = minimize(neg_m11, [g2[i], g3[j]], method="L-BFGS-B", bounds=bnds,
                       options={"ftol": 1e-15, "gtol": 1e-12})
        maxima[0] = max(-res.fun, d[i, j, 0])

        def neg_m22(z: np.ndarray) -> float:
            return -self.mass_matrix([0.0, 0.0, z[0]])[1, 1]

        j = int(np.argmax(d[0, :, 1]))
        res = minimize(neg_m22, [g3[j]], method="L-BFGS-B", bounds=bnds[1:],
                       options={"ftol": 1e-15, "gtol": 1e-12})
        maxima[1] = max(-res.fun, d[0, j, 1])
        maxima[2] = d[:, :, 2].max()
        return maxima, float(d[:, :, 2].max() - d[:, :, 2].min())

    def targets(self) -> np.ndarray:
        """The five calibrated quantities, in the order of ``TARGET_NAMES``."""
        return np.concatenate([
            self.max_diagonal_straight(),
            [self.condition_number(POSTURE_FIG3), self.condition_number(POSTURE_FIG4)],
        ])


def target_errors(reached: np.ndarray) -> np.ndarray:
    """Relative errors of the diagonals and absolute errors of the condition numbers."""
    return np.concatenate([
        reached[:3] / TARGET_DIAGONAL - 1.0,
        reached[3:] - TARGET_CONDITION,
    ])


def residuals(x: np.ndarray, bounds: Bounds, scales: tuple[float, float]) -> np.ndarray:
    """Scaled target errors followed by a weak pull towards the prior."""
    reached = Arm.from_params(params_from_x(x, bounds)).targets()
    diag_scale, cond_scale = scales
    err = target_errors(reached) / np.r_[[diag_scale] * 3, [cond_scale] * 2]
    # Log masses so the prior pull is relative; COM fraction and spread are already O(1).
    prior = np.concatenate([
        np.log(x[0:3] / PRIOR_MASS), x[3:6] - PRIOR_COM, x[6:9] - PRIOR_SPREAD,
    ])
    return np.concatenate([err, PRIOR_WEIGHT * prior])


def variable_bounds(bounds: Bounds) -> tuple[np.ndarray, np.ndarray]:
    """Box bounds on x = (m_1..3, c_1..3 / l_1..3, s_1..3)."""
    lo = np.r_[bounds.mass_lo, bounds.com_lo, [0.0] * 3]
    hi = np.r_[bounds.mass_hi, bounds.com_hi, [1.0] * 3]
    return lo, hi


def starts(bounds: Bounds, n: int, seed: int = 20240613) -> list[np.ndarray]:
    """The prior (clipped into the box) and ``n - 1`` seeded uniform starts."""
    lo, hi = variable_bounds(bounds)
    prior = np.clip(np.r_[PRIOR_MASS, PRIOR_COM, PRIOR_SPREAD], lo, hi)
    rng = np.random.default_rng(seed)
    # Masses drawn log-uniformly: their bounds span one to five decades.
    log_lo, log_hi = np.log(lo[:3]), np.log(hi[:3])
    out = [prior]
    for _ in range(n - 1):
        x = rng.uniform(lo, hi)
        x[:3] = np.exp(rng.uniform(log_lo, log_hi))
        out.append(x)
    return out


def fit(bounds: Bounds, scales: tuple[float, float], n_starts: int) -> np.ndarray:
    """Multi-start bounded least squares; returns the best x."""
    lo, hi = variable_bounds(bounds)
    best = None
    for x0 in starts(bounds, n_starts):
        sol = least_squares(
            residuals, x0, bounds=(lo, hi), args=(bounds, scales), method="trf",
            x_scale="jac", diff_step=1e-6, ftol=1e-14, xtol=1e-14, gtol=1e-14,
            max_nfev=3000,
        )
        if best is None or sol.cost < best.cost:
            best = sol
    return best.x


def round_params(params: ArmParams, digits: int = 6) -> ArmParams:
    """Round to ``digits`` significant digits so the URDF reads cleanly."""
    def rnd(a: np.ndarray) -> np.ndarray:
        return np.array([float(f"{v:.{digits}g}") for v in a])

    return ArmParams(mass=rnd(params.mass), com=rnd(params.com), izz=rnd(params.izz))


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same directory."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def print_targets(reached: np.ndarray, title: str) -> None:
    """Table of target, reached value and error for the five quantities."""
    print(title)
    targets = np.r_[TARGET_DIAGONAL, TARGET_CONDITION]
    err = target_errors(reached)
    print(f"  {'quantity':<11} {'target':>8} {'reached':>12} {'abs err':>11} {'rel err':>10}")
    for name, t, r, e in zip(TARGET_NAMES, targets, reached, err):
        print(f"  {name:<11} {t:8.4f} {r:12.6f} {r - t:+11.2e} {(r - t) / t:+10.2%}")
    print(f"  max |rel err| diagonals {np.abs(err[:3]).max():.2%}, "
          f"max |abs err| condition numbers {np.abs(err[3:]).max():.2e}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="URDF to write")
    parser.add_argument("--starts", type=int, default=12, help="number of starts per fit")
    parser.add_argument("--no-conflict-check", action="store_true",
                        help="skip the fits that show the targets conflict")
    args = parser.parse_args(argv)
    # The straight-arm shortcut for the max diagonals needs q2 = q3 = 0 inside the limits.
    assert all(LOWER_LIMITS[k] < 0.0 < UPPER_LIMITS[k] for k in (1, 2))

    x = fit(PLAUSIBLE, COND_FIRST, args.starts)
    params = round_params(params_from_x(x, PLAUSIBLE))
    # The header comment quotes the reached values; the comment does not change the model.
    text = urdf_text(params, Arm.from_params(params).targets())
    write_atomic(args.out, text)

    # Everything below is evaluated on the file as written.
    arm = Arm(pin.buildModelFromUrdf(str(args.out)))
    reached = arm.targets()
    lo, hi = inertia_bounds(params.mass, params.com, PLAUSIBLE)
    print(f"wrote {args.out}")
    print("fitted link parameters (COM on the link x-axis, Izz about the COM):")
    for i in range(3):
        print(f"  link{i + 1}: m = {params.mass[i]:8.4f} kg   c = {params.com[i]:.4f} m "
              f"({params.com[i] / LINK_LENGTHS[i]:.3f} l)   Izz = {params.izz[i]:.6f} kg m^2 "
              f"(bounds [{lo[i]:.6f}, {hi[i]:.6f}])")
    print_targets(reached, "targets (evaluated on the written URDF):")

    search, spread33 = arm.max_diagonal_search()
    print("check of the max diagonals by grid + local refinement over the joint limits:")
    print(f"  search {np.array2string(search, precision=6)}  straight arm "
          f"{np.array2string(reached[:3], precision=6)}  max diff "
          f"{np.abs(search - reached[:3]).max():.1e}; M33 spread {spread33:.1e}")
    for name, q in (("Fig.3", POSTURE_FIG3), ("Fig.4", POSTURE_FIG4)):
        p = arm.tool_xy(q)
        print(f"  tool at {name} posture: ({p[0]:.4f}, {p[1]:.4f}) m, "
              f"paper ({TOOL_POINT[0]}, {TOOL_POINT[1]}); |diff| "
              f"{np.linalg.norm(p - TOOL_POINT):.1e} m (angles rounded to 0.1 deg)")

    if not args.no_conflict_check:
        print("conflict check (only physical bounds: m > 0, 0 <= c <= l, Izz >= 0, mass"
              " within 0.5 m of the link):")
        for label, scales in (("condition numbers first", COND_FIRST),
                              ("diagonals first", DIAG_FIRST)):
            xc = fit(PHYSICAL, scales, args.starts)
            print_targets(Arm.from_params(params_from_x(xc, PHYSICAL)).targets(),
                          f" best fit, {label}:")


if __name__ == "__main__":
    main()
