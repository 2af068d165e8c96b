"""Pinocchio kinematics of TIAGo (example-robot-data URDF), reduced to the moving joints.

The reduced model keeps the planar base (x, y, yaw as one Pinocchio ``JointModelPlanar``,
stored as ``[x, y, cos(yaw), sin(yaw)]`` so ``nq != nv``), the torso lift joint and the 7 arm
joints. Every other joint (wheels -- continuous joints stored as cos/sin --, head, hand) is
locked at a reference configuration. The controller works in "dof" vectors of length 11:
``DOF_NAMES = (base_x, base_y, base_yaw, torso_lift_joint, arm_1_joint..arm_7_joint)``;
``q_from_dofs``/``dofs_from_q`` convert to and from Pinocchio's ``q`` (length 12).

Joint names map one to one to the URDF (and to PyBullet's joint names); nothing is mapped by
index.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib

import numpy as np
import pinocchio as pin

from sim.assets import tiago_urdf_path

BASE_DOF_NAMES = ("base_x", "base_y", "base_yaw")
ARM_JOINT_NAMES = ("torso_lift_joint",) + tuple(f"arm_{i}_joint" for i in range(1, 8))
DOF_NAMES = BASE_DOF_NAMES + ARM_JOINT_NAMES
N_DOF = len(DOF_NAMES)
HAND_FRAME = "hand_grasping_frame"

# PMB2 base controller limits (issue 6): linear 1.0 m/s, 0.5 m/s^2, 5 m/s^3; angular
# 1.05 rad/s, 1.05 rad/s^2. The base is moved kinematically as a planar (holonomic) joint; each
# of x and y gets limit / sqrt(2) so that the planar speed/acc/jerk norm never exceeds the PMB2
# limit. The angular jerk is not given by PMB2; we use 5 rad/s^3.
BASE_LINEAR_LIMITS = (1.0, 0.5, 5.0)
BASE_ANGULAR_LIMITS = (1.05, 1.05, 5.0)
# Documented (not in the URDF) acceleration / jerk limits for torso and arm.
TORSO_ACC_LIMIT = 0.5  # m/s^2
TORSO_JERK_LIMIT = 5.0  # m/s^3
ARM_ACC_LIMIT = 8.0  # rad/s^2
ARM_JERK_LIMIT = 80.0  # rad/s^3
# Base workspace bound used as position "limits" for the planar dofs (metres / radians).
BASE_XY_BOUND_M = 5.0
BASE_YAW_BOUND_RAD = np.pi


try:  # the gufunc behind np.linalg.eigh (see _eigh)
    from numpy.linalg._umath_linalg import eigh_lo as _eigh_lo
except ImportError:  # pragma: no cover - another NumPy layout: the public wrapper
    _eigh_lo = None

MAX_REMEMBERED_IK = 100_000  # IK answers a TiagoKinematics keeps (~60 MB at most; a hard episode asks ~10k)


@dataclasses.dataclass
class IKResult:
    """Outcome of an inverse-kinematics solve."""

    success: bool
    dofs: np.ndarray  # (N_DOF,) final configuration (best found)
    residual: float  # norm of the 6D log error (m / rad mixed), at the final iterate
    position_error_m: float
    rotation_error_rad: float
    iterations: int
    message: str = ""


class TiagoKinematics:
    """Reduced Pinocchio model of TIAGo (planar base + torso + 7-dof arm)."""

    def __init__(self, urdf_path: str | pathlib.Path | None = None,
                 locked_positions: dict[str, float] | None = None):
        self.urdf_path = pathlib.Path(urdf_path) if urdf_path is not None else tiago_urdf_path()
        self.n_iterations = 0  # IK iterations run by this instance (a planner's work counter)
        self._solved: dict[tuple, IKResult] = {}  # remembered solves (see ik)
        # called with (kinematics, target, dofs_init, keyword arguments, result) after every
        # solve that ik() computed (not remembered): what a benchmark records or counts
        self.solve_observers: list = []
        full = pin.buildModelFromUrdf(str(self.urdf_path), pin.JointModelPlanar())
        self.full_model = full
        keep = set(ARM_JOINT_NAMES) | {"root_joint"}
        q_ref = pin.neutral(full)
        locked_positions = dict(locked_positions or {})
        for name, value in locked_positions.items():
            jid = full.getJointId(name)
            if jid >= full.njoints:
                raise KeyError(f"unknown joint {name!r}")
            if full.joints[jid].nq != 1:
                raise ValueError(f"joint {name!r} is not a 1-dof joint")
            q_ref[full.joints[jid].idx_q] = value
        lock_ids = [full.getJointId(n) for n in full.names[1:] if n not in keep]
        self.model = pin.buildReducedModel(full, lock_ids, q_ref)
        self.data = self.model.createData()
        m = self.model
        # index of each dof in q / v, by name
        root = m.joints[m.getJointId("root_joint")]
        self._root_iq, self._root_iv = root.idx_q, root.idx_v
        self._arm_iq = np.array([m.joints[m.getJointId(n)].idx_q for n in ARM_JOINT_NAMES])
        self._arm_iv = np.array([m.joints[m.getJointId(n)].idx_v for n in ARM_JOINT_NAMES])
        # v-index of each dof (base x, y, yaw -> planar v is [vx, vy, wz] in the base frame)
        self._dof_iv = np.concatenate([np.arange(3) + self._root_iv, self._arm_iv])
        self.hand_frame_id = m.getFrameId(HAND_FRAME)
        if self.hand_frame_id >= m.nframes:
            raise KeyError(f"frame {HAND_FRAME!r} missing from the URDF")
        lo = np.array([m.lowerPositionLimit[i] for i in self._arm_iq])
        hi = np.array([m.upperPositionLimit[i] for i in self._arm_iq])
        vel = np.array([m.velocityLimit[i] for i in self._arm_iv])
        b = BASE_XY_BOUND_M
        s2 = np.sqrt(2.0)
        self.lower = np.concatenate([[-b, -b, -BASE_YAW_BOUND_RAD], lo])
        self.upper = np.concatenate([[b, b, BASE_YAW_BOUND_RAD], hi])
        self.max_velocity = np.concatenate([[BASE_LINEAR_LIMITS[0] / s2] * 2,
                                            [BASE_ANGULAR_LIMITS[0]], vel])
        self.max_acceleration = np.array(
            [BASE_LINEAR_LIMITS[1] / s2] * 2 + [BASE_ANGULAR_LIMITS[1], TORSO_ACC_LIMIT]
            + [ARM_ACC_LIMIT] * 7)
        self.max_jerk = np.array(
            [BASE_LINEAR_LIMITS[2] / s2] * 2 + [BASE_ANGULAR_LIMITS[2], TORSO_JERK_LIMIT]
            + [ARM_JERK_LIMIT] * 7)
        self._reach = self._reach_bound()

    def _reach_bound(self) -> tuple | None:
        """What :meth:`wrist_beyond_reach` needs, from the model: the arm_1 axis (vertical
        through a point of the base frame at torso 0), the circle arm_2's origin turns on about
        it (radius, height), and the arm's longest possible stretch from arm_2's origin to
        arm_7's (the sum of the joint offsets in between: no posture stretches it further).
        None (the test then never answers True) where the model is not shaped so."""
        m = self.model
        ids = [m.getJointId(n) for n in ARM_JOINT_NAMES]
        torso, arm1, arm2 = ids[:3]
        if (m.parents[torso] != m.getJointId("root_joint") or m.parents[arm1] != torso
                or m.joints[torso].shortname() != "JointModelPZ" or m.joints[arm1].shortname() != "JointModelRZ"
                or any(m.parents[b] != a for a, b in zip(ids[1:], ids[2:]))
                or m.frames[self.hand_frame_id].parentJoint != ids[-1]):
            return None
        arm1_in_base = m.jointPlacements[torso] * m.jointPlacements[arm1]  # at torso 0
        if not np.allclose(arm1_in_base.rotation[:, 2], [0.0, 0.0, 1.0], atol=1e-9):
            return None
        t2 = m.jointPlacements[arm2].translation  # in the arm_1 joint's frame: turns about its z
        stretch = float(sum(np.linalg.norm(m.jointPlacements[j].translation) for j in ids[3:]))
        return (arm1_in_base.translation[:2].copy(), float(np.hypot(t2[0], t2[1])),
                float(arm1_in_base.translation[2] + t2[2]), stretch,
                m.frames[self.hand_frame_id].placement.inverse())

    def wrist_beyond_reach(self, pose: pin.SE3, base_xyyaw, torso_m: float | None = None,
                           margin_m: float = 0.01) -> bool:
        """True only if no arm posture puts the hand frame at ``pose`` from this base pose:
        the wrist (arm_7's joint origin, fixed by ``pose`` whatever arm_7 does) lies more
        than the arm's longest stretch (plus ``margin_m``) from every point arm_2's origin
        can take, with the torso at ``torso_m`` or, if None, anywhere in its range. A
        necessary condition of any IK success (a cheap test before one); False when unsure."""
        if self._reach is None:
            return False
        axis_xy, radius, height, stretch, joint_in_hand = self._reach
        wrist = (pose * joint_in_hand).translation
        x, y, yaw = (float(v) for v in np.asarray(base_xyyaw, float)[:3])
        c, s = math.cos(yaw), math.sin(yaw)
        ax = x + c * axis_xy[0] - s * axis_xy[1]
        ay = y + s * axis_xy[0] + c * axis_xy[1]
        if torso_m is None:
            lo, hi = height + self.lower[3], height + self.upper[3]
        else:
            lo = hi = height + float(torso_m)
        dz = max(lo - wrist[2], wrist[2] - hi, 0.0)
        return math.hypot(math.hypot(wrist[0] - ax, wrist[1] - ay) - radius, dz) > stretch + margin_m

    # ---------------------------------------------------------------- conversions
    def q_from_dofs(self, dofs: np.ndarray) -> np.ndarray:
        dofs = np.asarray(dofs, dtype=float)
        q = pin.neutral(self.model)
        i = self._root_iq
        q[i:i + 4] = [dofs[0], dofs[1], np.cos(dofs[2]), np.sin(dofs[2])]
        q[self._arm_iq] = dofs[3:]
        return q

    def dofs_from_q(self, q: np.ndarray) -> np.ndarray:
        i = self._root_iq
        yaw = np.arctan2(q[i + 3], q[i + 2])
        return np.concatenate([[q[i], q[i + 1], yaw], q[self._arm_iq]])

    def dofs_from_dict(self, joint_positions: dict[str, float], base_xyyaw) -> np.ndarray:
        return np.concatenate([np.asarray(base_xyyaw, float),
                               [joint_positions[n] for n in ARM_JOINT_NAMES]])

    def neutral_dofs(self) -> np.ndarray:
        """A tucked-in-front, collision-free default posture (inside all limits)."""
        return np.array([0.0, 0.0, 0.0, 0.15, 0.2, -1.34, -0.2, 1.94, -1.57, 1.37, 0.0])

    # ---------------------------------------------------------------- kinematics
    def frame_pose(self, dofs: np.ndarray, frame: str = HAND_FRAME) -> pin.SE3:
        """World pose of a URDF frame (link frame) at configuration ``dofs``."""
        fid = self.model.getFrameId(frame)
        if fid >= self.model.nframes:
            raise KeyError(f"unknown frame {frame!r}")
        q = self.q_from_dofs(dofs)
        pin.framesForwardKinematics(self.model, self.data, q)
        return pin.SE3(self.data.oMf[fid])

    def hand_pose(self, dofs: np.ndarray) -> pin.SE3:
        return self.frame_pose(dofs, HAND_FRAME)

    def within_limits(self, dofs: np.ndarray, margin: float = 0.0) -> bool:
        d = np.asarray(dofs)
        return bool(np.all(d >= self.lower + margin) and np.all(d <= self.upper - margin))

    def limit_margin(self, dofs: np.ndarray) -> float:
        """Smallest distance to a torso/arm joint limit (the base has no hard limit)."""
        d = np.asarray(dofs)[3:]
        return float(np.min(np.minimum(d - self.lower[3:], self.upper[3:] - d)))

    def ik(self, target: pin.SE3, dofs_init: np.ndarray, *, move_base: bool = False,
           move_torso: bool = True,
           frame: str = HAND_FRAME, eps_pos_m: float = 1e-4, eps_rot_rad: float = 1e-3,
           max_iterations: int = 200, damping: float = 1e-4, step: float = 1.0,
           posture_gain: float = 0.1, rot_weight: float = 1.0,
           posture_dofs: np.ndarray | None = None) -> IKResult:
        """Damped-least-squares IK (after Pinocchio's ``inverse-kinematics.py`` example).

        Solves ``frame(q) = target`` over the arm joints, the torso (unless ``move_torso`` is
        False: it then stays at ``dofs_init``'s value) and the planar base when ``move_base``,
        clamping to the URDF joint limits at every step. A small posture term pulls the
        redundant dofs towards ``dofs_init``. Returns an :class:`IKResult`; ``success`` is
        False when the iterations run out before reaching tolerance (e.g. an unreachable
        target), and ``dofs`` is then the closest configuration found. ``posture_dofs``
        (default ``dofs_init``) is the configuration the null-space term pulls towards (the
        base x, y, yaw too when ``move_base``).

        A solve is a pure function of its arguments, so each answer is remembered (at most
        :data:`MAX_REMEMBERED_IK`): a re-plan that repeats a search (a re-target back to a cup
        planned before, from where that plan started) gets the same answers at once, and
        ``n_iterations`` still counts the iterations they took, so the work-counted planning
        limit, and with it every plan, is the same as without the memory.
        """
        key = (target.homogeneous.tobytes(), np.asarray(dofs_init, float).tobytes(), move_base, move_torso, frame,
               eps_pos_m, eps_rot_rad, max_iterations, damping, step, posture_gain, rot_weight,
               None if posture_dofs is None else np.asarray(posture_dofs, float).tobytes())
        known = self._solved.get(key)
        if known is not None:  # the same question again (a re-plan repeating a search): same answer, same work
            self.n_iterations += known.iterations
            return dataclasses.replace(known, dofs=known.dofs.copy())
        kwargs = dict(move_base=move_base, move_torso=move_torso, frame=frame, eps_pos_m=eps_pos_m,
                      eps_rot_rad=eps_rot_rad, max_iterations=max_iterations, damping=damping, step=step,
                      posture_gain=posture_gain, rot_weight=rot_weight, posture_dofs=posture_dofs)
        result = self.solve(target, dofs_init, **kwargs)
        for observe in self.solve_observers:
            observe(self, target, dofs_init, kwargs, result)
        if len(self._solved) >= MAX_REMEMBERED_IK:
            self._solved.clear()
        self._solved[key] = dataclasses.replace(result, dofs=result.dofs.copy())
        return result

    def solve(self, target: pin.SE3, dofs_init: np.ndarray, *, move_base: bool, move_torso: bool, frame: str,
              eps_pos_m: float, eps_rot_rad: float, max_iterations: int, damping: float, step: float,
              posture_gain: float, rot_weight: float, posture_dofs: np.ndarray | None) -> IKResult:
        """One solve of :meth:`ik` computed anew (not remembered; counted in ``n_iterations``)."""
        m, data = self.model, self.data
        fid = m.getFrameId(frame)
        dofs0 = np.clip(np.asarray(dofs_init, float), self.lower, self.upper)
        q = self.q_from_dofs(dofs0)
        q_start = q.copy()
        if posture_dofs is not None:
            dofs0 = np.asarray(posture_dofs, float)
        sel = np.array(([0, 1, 2] if move_base else []) + ([3] if move_torso else []) + list(range(4, N_DOF)))
        cols = self._dof_iv[sel]
        bounded = sel >= 3  # the planar base has no hard limit
        lo_reach, hi_reach = self.lower[sel] + 1e-9, self.upper[sel] - 1e-9  # "sitting on a limit"
        arm_sel = sel[bounded] - 3  # the selected torso/arm dofs, as indices into q[arm_iq]
        posture_sel = dofs0[sel]
        arm_iq, arm_lo, arm_hi = self._arm_iq, self.lower[3:], self.upper[3:]
        w = np.array([1.0, 1.0, 1.0, rot_weight, rot_weight, rot_weight])  # task weights (diagonal)
        w_col = w[:, None]
        weighted = rot_weight != 1.0  # (a weight of 1 changes nothing: x * 1.0 == x)
        oMf = data.oMf
        best = (np.inf, q.copy(), np.inf, np.inf)
        it = best_it = 0
        halved = False
        for it in range(1, max_iterations + 1):
            pin.forwardKinematics(m, data, q)
            pin.updateFramePlacement(m, data, fid)
            iMd = oMf[fid].actInv(target)
            err = pin.log(iMd).vector  # in the local frame
            ep, er = err[:3], err[3:]
            pe, re = math.sqrt(ep.dot(ep)), math.sqrt(er.dot(er))  # (what np.linalg.norm computes)
            res = math.sqrt(err.dot(err))
            if res < 0.999 * best[0]:
                best_it = it
            if res < best[0]:
                best = (res, q.copy(), pe, re)
            if pe < eps_pos_m and re < eps_rot_rad:
                best = (res, q.copy(), pe, re)  # converged (an earlier iterate may have a smaller mixed residual)
                break
            if it - best_it > 20:
                if step > 0.25 and not halved and best[2] < 0.02 and best[3] < 0.2:
                    # stalled close to the target (seen with a seed on several joint limits at
                    # once, where full steps pin the joints back onto their limits; 7 mm short):
                    # start once more from the seed with half the step before reporting a
                    # failure (far-off stalls, e.g. unreachable targets, fail at once as before)
                    halved, step, best_it = True, 0.5 * step, it
                    q = q_start.copy()
                    continue
                break  # no progress for 20 iterations (limit or singularity): report failure
            J = pin.computeFrameJacobian(m, data, q, fid, pin.ReferenceFrame.LOCAL)
            J = -pin.Jlog6(iMd.inverse()) @ J
            Jw, e = (w_col * J[:, cols], w * err) if weighted else (J[:, cols], err)
            now_sel, posture = self._posture_pull(q, sel, posture_sel, dofs0, arm_sel, move_base)
            # joints sitting on a limit are frozen (active set) so the clamp never stalls
            # the solve; the posture pull towards dofs_init acts in the task's null space
            at_lo = bounded & (now_sel <= lo_reach)
            at_hi = bounded & (now_sel >= hi_reach)
            dv = _damped_step(Jw, e, posture, damping, posture_gain)
            if at_lo.any() or at_hi.any():
                blocked = (at_lo & (dv < 0)) | (at_hi & (dv > 0))
                if blocked.any():  # freeze the joints the step pushes into their limits, once
                    active = ~blocked
                    dv = _damped_step(Jw * active, e, posture * active, damping, posture_gain)
            v = np.zeros(m.nv)
            v[cols] = step * dv
            q = pin.integrate(m, q, v)
            q[arm_iq] = np.minimum(np.maximum(q[arm_iq], arm_lo), arm_hi)
        else:
            it = max_iterations
        res, qb, pe, re = best
        ok = pe < eps_pos_m and re < eps_rot_rad
        msg = "converged" if ok else (
            f"did not converge: position error {pe * 1000:.1f} mm, rotation error "
            f"{np.degrees(re):.2f} deg after {it} iterations (target unreachable?)")
        self.n_iterations += it
        return IKResult(success=ok, dofs=self.dofs_from_q(qb), residual=res,
                        position_error_m=pe, rotation_error_rad=re, iterations=it, message=msg)

    def _posture_pull(self, q, sel, posture_sel, dofs0, arm_sel, move_base: bool) -> tuple[np.ndarray, np.ndarray]:
        """(the selected dofs now, the posture term's pull toward ``dofs0``) of an IK iteration."""
        if not move_base:
            now_sel = q[self._arm_iq][arm_sel]
            return now_sel, posture_sel - now_sel
        d_now = self.dofs_from_q(q)
        now_sel = d_now[sel]
        posture = posture_sel - now_sel
        # planar joint velocity is expressed in the base frame
        c, sn = np.cos(d_now[2]), np.sin(d_now[2])
        dx, dy = dofs0[:2] - d_now[:2]
        posture[:2] = [c * dx + sn * dy, -sn * dx + c * dy]
        posture[2] = float(np.arctan2(np.sin(dofs0[2] - d_now[2]), np.cos(dofs0[2] - d_now[2])))
        return now_sel, posture


# Eigenvalues of J J^T below this fraction of the largest count as zero in the null-space
# projector (singular values of J below 1e-5 of the largest; exactly rank-deficient Jacobians,
# e.g. with joints frozen on their limits, give ~1e-16 here).
_RANK_EIGENVALUE_RATIO = 1e-10


def _eigh(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.linalg.eigh(a)`` of a real symmetric matrix: the same LAPACK routine, called without
    the wrapper's checks (half of its cost on these 6 x 6 matrices, the IK's most frequent call);
    the wrapper itself wherever the routine did not converge (it then raises ``LinAlgError``)."""
    if _eigh_lo is None:
        return np.linalg.eigh(a)
    lam, Q = _eigh_lo(a, signature="d->dd")
    if lam[0] != lam[0]:  # NaN: no convergence (NumPy warns)
        return np.linalg.eigh(a)
    return lam, Q


def _damped_step(Jr: np.ndarray, e: np.ndarray, posture: np.ndarray, damping: float,
                 posture_gain: float) -> np.ndarray:
    """One damped-least-squares step with a null-space posture term:
    ``-Jr^T (Jr Jr^T + damping I)^-1 e + posture_gain (I - Jr^+ Jr) posture``.

    Both come from one symmetric eigendecomposition ``Jr Jr^T = Q diag(lam) Q^T``: the damped
    inverse is ``Q diag(1 / (lam + damping)) Q^T`` and ``Jr^+ Jr = Jr^T Q_r diag(1 / lam_r)
    Q_r^T Jr`` over the nonzero eigenvalues (the right singular vectors of ``Jr`` are
    ``Jr^T Q_r / sqrt(lam_r)``). Equal to the pseudo-inverse formulas to ~1e-11 on these 6 x 8
    matrices (unless a singular value lies between 1e-15 and 1e-5 of the largest, where
    ``np.linalg.pinv`` would keep it), and ~3x cheaper than its SVD plus an ``inv`` (the IK's
    main cost).
    """
    lam, Q = _eigh(Jr @ Jr.T)
    task = Jr.T @ (Q @ ((Q.T @ e) / (lam + damping)))
    QtJ = Q.T @ Jr
    if lam[0] <= _RANK_EIGENVALUE_RATIO * lam[-1]:
        keep = lam > _RANK_EIGENVALUE_RATIO * lam[-1]
        QtJ, lam = QtJ[keep], lam[keep]
    projected = QtJ.T @ ((QtJ @ posture) / lam)
    return -task + posture_gain * (posture - projected)
