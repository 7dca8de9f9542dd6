"""Kinematics of the 5-DOF gimbal haptic interface (haptic interface paper, Sec. 2.2).

Joint vector ``q = (q1, q2, q3, q4)``: pitch arm angle ``q1`` (about the base x axis), yaw
arm angle ``q2`` (about the base y axis), roll ``q3`` (about the shaft) and the insertion
actuator angle ``q4`` (insertion ``l = r q4``, eq. (2)). The grasp joint ``q5`` is
decoupled and not part of these maps.

Conventions (see ``docs/haptic.md``):

- ``R_base_tool = Rx(theta1) Ry(alpha) Rz(gamma)`` (eq. (1)) with ``theta1 = q1``,
  ``gamma = q3`` (eq. (2)) and ``alpha = atan2(c1 s2, c2)`` (eq. (6), written with atan2).
- The tool axis ``z5`` points from the gimbal centre towards the tip; at ``q = 0`` it is the
  base ``+z`` axis. The tip is ``p = l z5`` (eq. (8)).
- The Jacobian (eq. (15)) maps joint rates to the tool's *body-frame* angular velocity
  ``omega_5^5`` and the insertion rate ``dl/dt``.

Errata handled here (derivations in ``docs/haptic.md``):

- eq. (7) entry (3, 1) is ``s1 s3 - c1^2 s2 c3 / sqrt(e)`` (printed ``-c1 s2 c3 / sqrt(e) + s1 s3``);
  we never use the printed matrix: the rotation is built from eq. (1).
- eq. (8) as extracted has garbled signs; the tip is ``l (c1 s2, -s1 c2, c1 c2) / sqrt(e)``.
- eq. (9): with that tip, ``q1 = atan2(-y_p, z_p)`` and ``q2 = atan2(x_p, z_p)`` (the printed
  ``q2 = atan(-x_p / z_p)`` has the wrong sign).
- eq. (15) is the body-frame Jacobian and agrees with finite differences; its 3x3 rotational
  block factors as ``diag(Rz(q3)^T_2x2, 1) K(q1, q2)``, so its singular values (and the
  condition number, eq. (17)) do not depend on the roll ``q3``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from trocar._validation import check_array, check_positive
from trocar.errors import SingularJacobianError, ValidationError

#: Radius of the insertion pinion, m (``r`` of eq. (2), "actuator 4 pulley radius").
#: The paper does not print it. We take a standard module-0.5, 26-tooth rack-and-pinion
#: (pitch radius 0.5 * 26 / 2 = 6.5 mm). The paper's 0.21 N*m insertion torque for
#: 30 N * 1.05 would imply r = 6.67 mm, which is within one tooth of this choice.
DEFAULT_TRANSMISSION_RATIO = 0.0065

#: Below this value of ``e = c1^2 s2^2 + c2^2`` the tool axis is undefined (q1, q2 both at +-90 deg).
_E_DEGENERATE = 1e-12


@dataclass(frozen=True)
class LinkLengths:
    """Link lengths of the mechanism (Fig. 3, Table 2), m.

    ``l1``/``l3`` are the half-spans of the pitch/yaw gimbal arms (pivot to the centre),
    ``l2``/``l4`` the heights of their slotted cross-bars above/below the centre along the
    shaft, ``l5`` the tool shaft length (interpretation of Fig. 3: see ``docs/haptic.md``).
    """

    l1: float = 0.135
    l2: float = 0.050
    l3: float = 0.135
    l4: float = 0.050
    l5: float = 0.300

    def __post_init__(self):
        for name in ("l1", "l2", "l3", "l4", "l5"):
            check_positive(getattr(self, name), f"link_lengths.{name}")

    def as_array(self) -> np.ndarray:
        """``(l1, l2, l3, l4, l5)`` in m, shape (5,)."""
        return np.array([self.l1, self.l2, self.l3, self.l4, self.l5])

    @classmethod
    def from_array(cls, values) -> LinkLengths:
        v = check_array(values, "link_lengths", (5,))
        return cls(*(float(x) for x in v))


#: Table 2 of the paper, optimised column: l1 = l3 = 135 mm, l2 = l4 = 50 mm, l5 = 300 mm.
PAPER_LINK_LENGTHS = LinkLengths()


@dataclass(frozen=True)
class JointLimits:
    """Joint ranges of the device, rad and m (Table 1: pitch 120 deg, yaw 120 deg, roll 280 deg).

    The insertion range is given on ``l`` (tip distance from the gimbal centre); by default
    it is set by the link lengths (``[l4, l5 - l2]``, a 200 mm stroke for Table 2).
    """

    q1: tuple[float, float] = (-np.pi / 3, np.pi / 3)
    q2: tuple[float, float] = (-np.pi / 3, np.pi / 3)
    q3: tuple[float, float] = (-np.deg2rad(140.0), np.deg2rad(140.0))
    insertion_m: tuple[float, float] | None = None


def _trig(q1, q2):
    c1, s1, c2, s2 = np.cos(q1), np.sin(q1), np.cos(q2), np.sin(q2)
    e = c1 * c1 * s2 * s2 + c2 * c2
    return c1, s1, c2, s2, e


def tool_axis(q1, q2) -> np.ndarray:
    """Unit tool axis ``z5 = z3`` in the base frame, eq. (4): ``(c1 s2, -s1 c2, c1 c2) / sqrt(e)``.

    Parameters
    ----------
    q1, q2 : array-like, rad (broadcast together)

    Returns
    -------
    ndarray, shape ``broadcast + (3,)``
    """
    c1, s1, c2, s2, e = _trig(np.asarray(q1, float), np.asarray(q2, float))
    inv = 1.0 / np.sqrt(np.maximum(e, _E_DEGENERATE))
    return np.stack([c1 * s2 * inv, -s1 * c2 * inv, c1 * c2 * inv], axis=-1)


def _k_entries(q1, q2):
    """Entries of ``K`` with ``J3 = diag(Rz(q3)^T_2x2, 1) K``:
    ``K = [[ca, 0, 0], [g, h, 0], [sa, 0, 1]]`` (rows: omega_x, omega_y, omega_z before the roll)."""
    c1, s1, c2, s2, e = _trig(q1, q2)
    e = np.maximum(e, _E_DEGENERATE)
    rs = np.sqrt(e)
    ca = c2 / rs
    sa = c1 * s2 / rs
    g = -s1 * s2 * c2 / e
    h = c1 / e
    return ca, sa, g, h, e


def rotation_jacobian(q) -> np.ndarray:
    """Rotational 3x3 block of eq. (15): ``omega_5^5 = J3 (dq1, dq2, dq3)``.

    Parameters
    ----------
    q : ndarray, shape (..., >=3), rad (validated by the caller)

    Returns
    -------
    ndarray, shape ``(..., 3, 3)``
    """
    q = np.asarray(q, float)
    ca, sa, g, h, _ = _k_entries(q[..., 0], q[..., 1])
    c3, s3 = np.cos(q[..., 2]), np.sin(q[..., 2])
    J = np.zeros(q.shape[:-1] + (3, 3))
    # Rows 1-2: Rz(q3)^T applied to (ca dq1, g dq1 + h dq2); row 3: sa dq1 + dq3.
    J[..., 0, 0] = c3 * ca + s3 * g
    J[..., 0, 1] = s3 * h
    J[..., 1, 0] = -s3 * ca + c3 * g
    J[..., 1, 1] = c3 * h
    J[..., 2, 0] = sa
    J[..., 2, 2] = 1.0
    return J


def rotation_jacobian_det(q1, q2) -> np.ndarray:
    """``det J3 = c1 c2 / e^(3/2)``, eq. (16) divided by ``r``."""
    c1, _, c2, _, e = _trig(np.asarray(q1, float), np.asarray(q2, float))
    return c1 * c2 / np.maximum(e, _E_DEGENERATE) ** 1.5


def rotation_singular_values(q1, q2) -> np.ndarray:
    """Singular values of the rotational Jacobian block, largest first, in closed form.

    ``J3 = Q K`` with ``Q`` orthogonal, so the singular values are those of
    ``K = [[ca, 0, 0], [g, h, 0], [sa, 0, 1]]``. The eigenvalues of the symmetric
    ``A = K^T K = [[1 + g^2, g h, sa], [g h, h^2, 0], [sa, 0, 1]]`` come from the
    trigonometric solution of its characteristic cubic (largest one), and the two others from
    ``tr A`` and ``det A = (ca h)^2`` (a quadratic), which keeps the small one accurate
    near singularities. Independent of the roll ``q3``.

    Accuracy: about 1e-15 relative, degrading to about 1e-9 relative where the two largest
    singular values coincide (e.g. along ``q2 = 0``): a cubic's double root is only
    ``sqrt(eps)``-conditioned in its coefficients (the acos of the trigonometric solution).

    Returns
    -------
    ndarray, shape ``broadcast(q1, q2) + (3,)``
    """
    ca, sa, g, h, _ = _k_entries(np.asarray(q1, float), np.asarray(q2, float))
    a11 = 1.0 + g * g
    a12 = g * h
    a13 = sa
    a22 = h * h
    a33 = np.ones_like(a11)
    tr = a11 + a22 + a33
    m = tr / 3.0
    d11, d22, d33 = a11 - m, a22 - m, a33 - m
    p2 = d11 * d11 + d22 * d22 + d33 * d33 + 2.0 * (a12 * a12 + a13 * a13)
    p = np.sqrt(p2 / 6.0)
    safe = p > 1e-15
    ps = np.where(safe, p, 1.0)
    # det(B) with B = (A - m I) / p, A[1, 2] = 0.
    detB = (d11 * (d22 * d33) - a12 * (a12 * d33) - a13 * (a13 * d22)) / ps**3
    r = np.clip(detB / 2.0, -1.0, 1.0)
    phi = np.arccos(r) / 3.0
    lam_max = np.where(safe, m + 2.0 * p * np.cos(phi), m)
    detA = (ca * h) ** 2
    s = np.maximum(tr - lam_max, 0.0)
    prod = detA / np.maximum(lam_max, 1e-300)
    disc = np.sqrt(np.maximum(s * s - 4.0 * prod, 0.0))
    lam_mid = 0.5 * (s + disc)
    lam_min = np.where(lam_mid > 0, prod / np.where(lam_mid > 0, lam_mid, 1.0), 0.0)
    return np.sqrt(np.stack([lam_max, lam_mid, lam_min], axis=-1))


def rotation_condition_number(q1, q2) -> np.ndarray:
    """Condition number ``sigma_max / sigma_min`` (eq. (17)) of the rotational block; inf when singular."""
    sv = rotation_singular_values(q1, q2)
    with np.errstate(divide="ignore"):
        return np.where(sv[..., 2] > 0, sv[..., 0] / np.where(sv[..., 2] > 0, sv[..., 2], 1.0), np.inf)


def _fmt_deg(x) -> str:
    return f"{np.rad2deg(x):.3f} deg"


@dataclass(frozen=True)
class HapticInterface:
    """The 5-DOF gimbal haptic interface (pitch, yaw, roll, insertion; grasp decoupled).

    Parameters
    ----------
    link_lengths : LinkLengths
        Table 2 (optimised) by default.
    transmission_ratio : float
        ``r`` of eq. (2), m/rad: insertion ``l = r q4``. Default 6.5 mm (see
        :data:`DEFAULT_TRANSMISSION_RATIO`).
    joint_limits : JointLimits
        Ranges used by :meth:`inverse` and :meth:`within_limits`; default Table 1.

    Notes
    -----
    All methods take ``q`` of shape (4,) or (N, 4) and return correspondingly batched arrays.
    """

    link_lengths: LinkLengths = field(default_factory=LinkLengths)
    transmission_ratio: float = DEFAULT_TRANSMISSION_RATIO
    joint_limits: JointLimits = field(default_factory=JointLimits)

    def __post_init__(self):
        check_positive(self.transmission_ratio, "transmission_ratio")
        if not isinstance(self.link_lengths, LinkLengths):
            object.__setattr__(self, "link_lengths", LinkLengths.from_array(self.link_lengths))
        lo, hi = self.insertion_range_m
        if not (0.0 < lo < hi):
            raise ValidationError(
                f"Expected an insertion range 0 < l_min < l_max, got [{lo:g}, {hi:g}] m (link lengths "
                f"{self.link_lengths})"
            )

    # ------------------------------------------------------------------ helpers
    @property
    def insertion_range_m(self) -> tuple[float, float]:
        """Allowed tip distance ``l`` from the gimbal centre, m (default ``[l4, l5 - l2]``)."""
        if self.joint_limits.insertion_m is not None:
            lo, hi = self.joint_limits.insertion_m
            return float(lo), float(hi)
        L = self.link_lengths
        return float(L.l4), float(L.l5 - L.l2)

    def check_q(self, q, name: str = "q") -> np.ndarray:
        """``q`` as a float array of shape (4,) or (N, 4) (q1, q2, q3, q4, rad), or ValidationError naming ``name``."""
        arr = check_array(q, name)
        if arr.ndim not in (1, 2) or arr.shape[-1] != 4:
            raise ValidationError(
                f"Expected {name} with shape (4,) or (N, 4) = (q1, q2, q3, q4) in rad, got {arr.shape}"
            )
        return arr

    # -------------------------------------------------------------- kinematics
    def insertion(self, q) -> np.ndarray:
        """Insertion ``l = r q4``, eq. (2), m."""
        q = self.check_q(q)
        return self.transmission_ratio * q[..., 3]

    def alpha(self, q) -> np.ndarray:
        """Yaw Euler angle ``alpha = atan2(c1 s2, c2)``, eq. (6), rad."""
        q = self.check_q(q)
        return np.arctan2(np.cos(q[..., 0]) * np.sin(q[..., 1]), np.cos(q[..., 1]))

    def forward(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Tool orientation and tip position, eqs. (1)-(8).

        Parameters
        ----------
        q : array-like, shape (4,) or (N, 4), rad

        Returns
        -------
        R_base_tool : ndarray, shape (3, 3) or (N, 3, 3)
            ``Rx(q1) Ry(alpha) Rz(q3)``, eq. (1).
        p_tip_base : ndarray, shape (3,) or (N, 3), m
            ``R (0, 0, l)``, eq. (8).

        Raises
        ------
        ValidationError
            Wrong shape, non-finite joints, or ``|q1| = |q2| = 90 deg`` where the tool axis is
            undefined (``e = 0``).
        """
        q = self.check_q(q)
        c1, s1, c2, s2, e = _trig(q[..., 0], q[..., 1])
        bad = e < _E_DEGENERATE
        if np.any(bad):
            i = int(np.flatnonzero(np.atleast_1d(bad))[0])
            qi = np.atleast_2d(q)[i]
            raise ValidationError(
                f"Expected q with e = c1^2 s2^2 + c2^2 > 0 (tool axis defined); q[{i}] = ({_fmt_deg(qi[0])}, "
                f"{_fmt_deg(qi[1])}) "
                "puts both gimbal arms at +-90 deg, where the tool axis is undefined"
            )
        rs = np.sqrt(e)
        ca, sa = c2 / rs, c1 * s2 / rs
        c3, s3 = np.cos(q[..., 2]), np.sin(q[..., 2])
        R = np.empty(q.shape[:-1] + (3, 3))
        # Rx(q1) Ry(alpha) Rz(q3), expanded.
        R[..., 0, 0] = ca * c3
        R[..., 0, 1] = -ca * s3
        R[..., 0, 2] = sa
        R[..., 1, 0] = c1 * s3 + s1 * sa * c3
        R[..., 1, 1] = c1 * c3 - s1 * sa * s3
        R[..., 1, 2] = -s1 * ca
        R[..., 2, 0] = s1 * s3 - c1 * sa * c3
        R[..., 2, 1] = s1 * c3 + c1 * sa * s3
        R[..., 2, 2] = c1 * ca
        lq = self.transmission_ratio * q[..., 3]
        p = R[..., :, 2] * lq[..., None]
        return R, p

    def tip_position(self, q) -> np.ndarray:
        """Tip position only, eq. (8), m; shape (3,) or (N, 3)."""
        return self.forward(q)[1]

    def inverse(self, p_tip, roll=0.0) -> np.ndarray:
        """Joint vector reaching a tip position, eq. (9) with consistent signs.

        ``q1 = atan2(-y_p, z_p)``, ``q2 = atan2(x_p, z_p)``, ``l = |p|``, ``q3 = roll``,
        ``q4 = l / r``. ``inverse(forward(q)[1], q[..., 2]) == q`` for every ``q`` inside the
        joint limits.

        Parameters
        ----------
        p_tip : array-like, shape (3,) or (N, 3), m, base frame
        roll : float or array-like of shape (N,), rad

        Raises
        ------
        ValidationError
            Wrong shape or non-finite values, or a target outside the reachable workspace
            (the message names the first offending target and the limit it violates).
        """
        p = check_array(p_tip, "p_tip")
        if p.ndim not in (1, 2) or p.shape[-1] != 3:
            raise ValidationError(f"Expected p_tip with shape (3,) or (N, 3), m, got {p.shape}")
        roll_arr = check_array(roll, "roll")
        if roll_arr.ndim > 1 or (roll_arr.ndim == 1 and (p.ndim != 2 or roll_arr.shape[0] != p.shape[0])):
            raise ValidationError(
                f"Expected roll as a scalar or shape ({p.shape[0] if p.ndim == 2 else 1},), got {roll_arr.shape}"
            )
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        l = np.sqrt(x * x + y * y + z * z)
        q1 = np.arctan2(-y, z)
        q2 = np.arctan2(x, z)
        q3 = np.broadcast_to(roll_arr, l.shape).astype(float)
        self._check_reachable(p, q1, q2, q3, l)
        return np.stack([q1, q2, q3, l / self.transmission_ratio], axis=-1)

    def _check_reachable(self, p, q1, q2, q3, l):
        lim = self.joint_limits
        lo, hi = self.insertion_range_m
        tests = [
            (np.atleast_1d(p[..., 2] <= 0.0), "z_p > 0 (the tip must lie on the tool side of the gimbal centre)"),
            (
                np.atleast_1d((q1 < lim.q1[0] - 1e-12) | (q1 > lim.q1[1] + 1e-12)),
                f"pitch q1 in [{_fmt_deg(lim.q1[0])}, {_fmt_deg(lim.q1[1])}]",
            ),
            (
                np.atleast_1d((q2 < lim.q2[0] - 1e-12) | (q2 > lim.q2[1] + 1e-12)),
                f"yaw q2 in [{_fmt_deg(lim.q2[0])}, {_fmt_deg(lim.q2[1])}]",
            ),
            (
                np.atleast_1d((q3 < lim.q3[0] - 1e-12) | (q3 > lim.q3[1] + 1e-12)),
                f"roll q3 in [{_fmt_deg(lim.q3[0])}, {_fmt_deg(lim.q3[1])}]",
            ),
            (
                np.atleast_1d((l < lo - 1e-12) | (l > hi + 1e-12)),
                f"insertion l = |p| in [{lo * 1e3:.1f}, {hi * 1e3:.1f}] mm",
            ),
        ]
        P = np.atleast_2d(p)
        Q = np.stack(
            np.broadcast_arrays(np.atleast_1d(q1), np.atleast_1d(q2), np.atleast_1d(q3), np.atleast_1d(l)), axis=-1
        )
        for bad, limit in tests:
            if np.any(bad):
                i = int(np.flatnonzero(bad)[0])
                pi, qi = P[i] * 1e3, Q[i]
                where = f"p_tip[{i}]" if p.ndim == 2 else "p_tip"
                raise ValidationError(
                    f"Target {where} = ({pi[0]:.3f}, {pi[1]:.3f}, {pi[2]:.3f}) mm is outside the reachable workspace: "
                    f"needs q1 = {_fmt_deg(qi[0])}, q2 = {_fmt_deg(qi[1])}, q3 = {_fmt_deg(qi[2])}, l = "
                    f"{qi[3] * 1e3:.3f} mm; limit: {limit}"
                )

    def within_limits(self, q) -> np.ndarray:
        """Boolean mask of configurations inside the joint limits."""
        q = self.check_q(q)
        lim = self.joint_limits
        lo, hi = self.insertion_range_m
        l = self.transmission_ratio * q[..., 3]
        return (
            (q[..., 0] >= lim.q1[0])
            & (q[..., 0] <= lim.q1[1])
            & (q[..., 1] >= lim.q2[0])
            & (q[..., 1] <= lim.q2[1])
            & (q[..., 2] >= lim.q3[0])
            & (q[..., 2] <= lim.q3[1])
            & (l >= lo)
            & (l <= hi)
        )

    # ---------------------------------------------------------------- velocity
    def jacobian(self, q) -> np.ndarray:
        """Jacobian of eq. (15): ``(omega_5^5, dl/dt) = J(q) dq``, shape (4, 4) or (N, 4, 4).

        Block diagonal: the rotational 3x3 block (body-frame angular velocity) and ``r``.
        """
        q = self.check_q(q)
        J = np.zeros(q.shape[:-1] + (4, 4))
        J[..., :3, :3] = rotation_jacobian(q)
        J[..., 3, 3] = self.transmission_ratio
        return J

    def jacobian_det(self, q) -> np.ndarray:
        """``det J = r c1 c2 / (s2^2 c1^2 + c2^2)^(3/2)``, eq. (16)."""
        q = self.check_q(q)
        return self.transmission_ratio * rotation_jacobian_det(q[..., 0], q[..., 1])

    def position_jacobian(self, q) -> np.ndarray:
        """Base-frame tip velocity Jacobian ``dp/dt = Jp dq``, shape (3, 4) or (N, 3, 4).

        Column ``i < 3``: ``l (R omega_i) x z5`` (``omega_i`` the i-th column of eq. (15)'s
        rotational block, rotated into the base frame); column 4: ``r z5``.
        """
        q = self.check_q(q)
        R, _ = self.forward(q)
        w_base = R @ rotation_jacobian(q)  # (..., 3, 3): columns are base angular velocities per joint
        z = R[..., :, 2]
        l = self.transmission_ratio * q[..., 3]
        Jp = np.zeros(q.shape[:-1] + (3, 4))
        Jp[..., :, :3] = np.cross(w_base, z[..., :, None], axisa=-2, axisb=-2, axisc=-2) * l[..., None, None]
        Jp[..., :, 3] = self.transmission_ratio * z
        return Jp

    def geometric_jacobian(self, q) -> np.ndarray:
        """Stacked base-frame ``(v_tip, omega)`` Jacobian, shape (6, 4) or (N, 6, 4)."""
        q = self.check_q(q)
        R, _ = self.forward(q)
        out = np.zeros(q.shape[:-1] + (6, 4))
        out[..., :3, :] = self.position_jacobian(q)
        out[..., 3:, :3] = R @ rotation_jacobian(q)
        return out

    # ------------------------------------------------------- isotropy, singular
    def singular_values(self, q, block: str = "rotation") -> np.ndarray:
        """Singular values (largest first) of the rotational block (default) or the full 4x4 J.

        The full matrix is block diagonal, so its singular values are those of the rotational
        block plus ``r`` (rad/s and m/s mixed: the full condition number depends on units).
        """
        q = self.check_q(q)
        sv = rotation_singular_values(q[..., 0], q[..., 1])
        if block == "rotation":
            return sv
        if block == "full":
            r = np.full(sv.shape[:-1] + (1,), self.transmission_ratio)
            return -np.sort(-np.concatenate([sv, r], axis=-1), axis=-1)
        raise ValidationError(f"Expected block in {{'rotation', 'full'}}, got {block!r}")

    def condition_number(self, q, block: str = "rotation") -> np.ndarray:
        """Condition number ``kappa = sigma_max / sigma_min``, eq. (17); inf at a singularity.

        ``block="rotation"`` (default) uses the 3x3 block of pitch, yaw and roll, which is what
        Fig. 7 shows (the 4x4 matrix mixes rad/s with m/s and its ``kappa`` is ~1/r).
        """
        sv = self.singular_values(q, block)
        with np.errstate(divide="ignore"):
            return np.where(sv[..., -1] > 0, sv[..., 0] / np.where(sv[..., -1] > 0, sv[..., -1], 1.0), np.inf)

    def is_singular(self, q, tol: float = 1e-9) -> np.ndarray:
        """True where ``|det J3| = |c1 c2| / e^(3/2) <= tol`` (eq. (16)): ``q1 = +-90`` or ``q2 = +-90 deg``."""
        q = self.check_q(q)
        c1, _, c2, _, e = _trig(q[..., 0], q[..., 1])
        return (np.abs(c1 * c2) <= tol * np.maximum(e, _E_DEGENERATE) ** 1.5) | (e < _E_DEGENERATE)

    def joint_rates(self, q, omega_tool, l_dot, *, sigma_min: float = 1e-6) -> np.ndarray:
        """Joint rates for a body-frame angular velocity and insertion rate (inverse of eq. (15)).

        Raises
        ------
        SingularJacobianError
            If the smallest singular value of the rotational block is below ``sigma_min``.
        """
        q = self.check_q(q)
        if q.ndim != 1:
            raise ValidationError(f"Expected a single q with shape (4,) for joint_rates, got {q.shape}")
        w = check_array(omega_tool, "omega_tool", (3,))
        ld = float(check_array(l_dot, "l_dot", ()))
        smin = float(self.singular_values(q)[-1])
        if smin < sigma_min:
            raise SingularJacobianError(
                f"Rotational Jacobian is singular at q = {np.rad2deg(q[:3]).round(3)} deg (sigma_min = {smin:.3g} < "
                f"{sigma_min:g})"
            )
        dq = np.empty(4)
        dq[:3] = np.linalg.solve(rotation_jacobian(q), w)
        dq[3] = ld / self.transmission_ratio
        return dq
