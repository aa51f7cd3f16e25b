"""Forward and inverse kinematics of the Panda's suction tip, on a private pybullet client.

The tip frame is the tool mount link (config/robots/*.yaml `tool_mount_link`) moved
`tip_offset_m` along its own z axis. Every pose this module solves for has the tool pointing
straight down (tip z axis = -base z) and is rotated by a yaw about the vertical: the tip x
axis is (cos yaw, sin yaw, 0) in the base frame.

pybullet's `calculateInverseKinematics` treats joint limits as soft and stops after one
damped least-squares pass, so `ik` repeats it from its own last answer and then checks the
result against the robot description's JointLimits itself.
"""

import os
from typing import List, Optional, Sequence, Tuple

import numpy as np
import pybullet
import pybullet_data

from tvf_executor.robot import load_robot_description, RobotDescription


class UnreachableError(ValueError):
    """No joint configuration within the limits puts the tip at the requested pose."""


def tip_rotation(tip_yaw: float) -> np.ndarray:
    """(3, 3) rotation of a downward-pointing tip turned by `tip_yaw` about the base z axis."""
    c, s = np.cos(tip_yaw), np.sin(tip_yaw)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def tip_yaw_of(pose: np.ndarray) -> float:
    """Yaw about the base z axis of the x axis of a 4x4 (or 3x3) pose."""
    rotation = np.asarray(pose)[:3, :3]
    return float(np.arctan2(rotation[1, 0], rotation[0, 0]))


def _rotation_to_quat_xyzw(rotation: np.ndarray) -> Tuple[float, float, float, float]:
    # Shepperd's method on the largest diagonal term, numerically safe for any rotation.
    m = rotation
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        quat = (m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1], 0.25 * s * s)
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        xyz = [0.0, 0.0, 0.0]
        xyz[i] = 0.25 * s * s
        xyz[j] = m[j, i] + m[i, j]
        xyz[k] = m[k, i] + m[i, k]
        quat = (*xyz, m[k, j] - m[j, k])
    quat = np.asarray(quat) / s
    return tuple(float(v) for v in quat / np.linalg.norm(quat))


def _rotation_angle(a: np.ndarray, b: np.ndarray) -> float:
    cos_angle = 0.5 * (np.trace(a.T @ b) - 1.0)
    return float(np.arccos(np.clip(cos_angle, -1.0, 1.0)))


def _as_vector(values, size: int, name: str) -> np.ndarray:
    vector = np.asarray(values, dtype=np.float64)
    if vector.shape != (size,) or not np.all(np.isfinite(vector)):
        raise ValueError(f'{name} must be {size} finite numbers, got {values!r}')
    return vector


class PandaKinematics:
    """Tip FK and tool-down IK for the arm of `description` (default: the default robot).

    Owns a pybullet DIRECT client; close it with `close()` or use the object as a context
    manager.
    """

    def __init__(self, description: Optional[RobotDescription] = None,
                 position_tolerance_m: float = 1e-3, orientation_tolerance_rad: float = 1e-2,
                 max_ik_repeats: int = 20, urdf_path: Optional[str] = None):
        if not position_tolerance_m > 0 or not orientation_tolerance_rad > 0:
            raise ValueError('IK tolerances must be positive, got '
                             f'{position_tolerance_m}, {orientation_tolerance_rad}')
        if int(max_ik_repeats) < 1:
            raise ValueError(f'max_ik_repeats must be at least 1, got {max_ik_repeats}')
        self.description = description if description is not None else \
            load_robot_description()
        self.limits = self.description.joint_limits
        self.position_tolerance_m = float(position_tolerance_m)
        self.orientation_tolerance_rad = float(orientation_tolerance_rad)
        self.max_ik_repeats = int(max_ik_repeats)
        # Repeating IK stops once it is this close: far below the acceptance tolerance.
        self._converged_m = min(1e-5, 0.01 * self.position_tolerance_m)
        self._tip_offset = np.array([0.0, 0.0, self.description.suction_tool.tip_offset_m])
        urdf = urdf_path or os.path.join(pybullet_data.getDataPath(), 'franka_panda/panda.urdf')
        self._client = pybullet.connect(pybullet.DIRECT)
        try:
            self._robot = pybullet.loadURDF(urdf, basePosition=[0, 0, 0], useFixedBase=True,
                                            physicsClientId=self._client)
            self._find_joints()
        except Exception:
            pybullet.disconnect(physicsClientId=self._client)
            raise

    def _find_joints(self):
        joint_by_name, link_by_name, movable = {}, {}, []
        for index in range(pybullet.getNumJoints(self._robot, physicsClientId=self._client)):
            info = pybullet.getJointInfo(self._robot, index, physicsClientId=self._client)
            joint_by_name[info[1].decode()] = index
            link_by_name[info[12].decode()] = index
            if info[2] != pybullet.JOINT_FIXED:
                movable.append(index)
        try:
            self._arm_joints = [joint_by_name[n] for n in self.description.model_joint_names]
            self._tool_link = link_by_name[self.description.tool_mount_link]
        except KeyError as error:
            raise ValueError(f'robot model lacks joint or link {error}') from error
        # calculateInverseKinematics answers one value per movable joint, in index order.
        self._ik_slots = [movable.index(j) for j in self._arm_joints]
        self._num_arm = len(self._arm_joints)

    # --- lifecycle --------------------------------------------------------------------
    def close(self):
        if self._client is not None:
            pybullet.disconnect(physicsClientId=self._client)
            self._client = None

    def __enter__(self) -> 'PandaKinematics':
        return self

    def __exit__(self, *exc_info):
        self.close()

    def _require_open(self):
        if self._client is None:
            raise RuntimeError('PandaKinematics is closed')

    # --- forward kinematics -----------------------------------------------------------
    def _set_joints(self, q: np.ndarray):
        for joint, value in zip(self._arm_joints, q):
            pybullet.resetJointState(self._robot, joint, float(value),
                                     physicsClientId=self._client)

    def _mount_pose(self) -> Tuple[np.ndarray, np.ndarray]:
        state = pybullet.getLinkState(self._robot, self._tool_link,
                                      computeForwardKinematics=True,
                                      physicsClientId=self._client)
        # Indices 4 and 5: the link frame itself (0 and 1 would be its centre of mass).
        rotation = np.array(pybullet.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        return np.array(state[4]), rotation

    def fk(self, q) -> np.ndarray:
        """4x4 pose of the suction tip in the base frame at arm joint positions q (7,)."""
        self._require_open()
        q = _as_vector(q, self._num_arm, 'joint positions')
        self._set_joints(q)
        position, rotation = self._mount_pose()
        pose = np.eye(4)
        pose[:3, :3] = rotation
        pose[:3, 3] = position + rotation @ self._tip_offset
        return pose

    def fk_batch(self, qs) -> np.ndarray:
        """(K, 4, 4) tip poses for (K, 7) joint positions."""
        qs = np.asarray(qs, dtype=np.float64)
        if qs.ndim != 2 or qs.shape[1] != self._num_arm:
            raise ValueError(f'joint positions must be (K, {self._num_arm}), got {qs.shape}')
        return np.array([self.fk(q) for q in qs]).reshape(len(qs), 4, 4)

    # --- inverse kinematics -----------------------------------------------------------
    def ik(self, tip_position, tip_yaw: float, q_seed) -> np.ndarray:
        """Joint positions (7,) putting the tip at `tip_position` (3,), pointing down, turned
        by `tip_yaw`; the solution nearest `q_seed` among the 2*k*pi turns of each joint.

        Raises UnreachableError with the reason when the best answer misses by more than
        the tolerances or breaks a joint limit.
        """
        self._require_open()
        target = _as_vector(tip_position, 3, 'tip position')
        q_seed = _as_vector(q_seed, self._num_arm, 'seed joint positions')
        if not np.isfinite(tip_yaw):
            raise ValueError(f'tip yaw must be finite, got {tip_yaw!r}')
        rotation = tip_rotation(float(tip_yaw))
        mount_target = target - rotation @ self._tip_offset
        quat = _rotation_to_quat_xyzw(rotation)
        failures = []
        seeds = [q_seed]
        if not np.allclose(q_seed, self.description.home_joint_positions):
            seeds.append(self.description.home_joint_positions)
        for seed in seeds:
            q = self._solve(mount_target, rotation, quat, self._pre_turned_seed(seed, tip_yaw))
            q = self._nearest_turns(q, q_seed)
            problems = self._problems(q, target, rotation)
            if not problems:
                return q
            failures.append(problems)
        reason = '; '.join(failures[0])
        raise UnreachableError(
            f'tip pose ({target[0]:.4f}, {target[1]:.4f}, {target[2]:.4f}) m, yaw '
            f'{float(tip_yaw):.4f} rad is unreachable: {reason}')

    def _pre_turned_seed(self, seed: np.ndarray, tip_yaw: float) -> np.ndarray:
        # One damped IK pass converges slowly when the wrist must turn far; joint 7 turns
        # the tool about its own axis, so rotate the seed's last joint by the missing yaw.
        seed = seed.copy()
        pose = self.fk(seed)
        if abs(pose[2, 2]) > 0.9:
            missing = np.angle(np.exp(1j * (tip_yaw - tip_yaw_of(pose))))
            # The tool z axis points down (-base z): +q7 turns the tip by -yaw.
            seed[-1] -= missing * -np.sign(pose[2, 2])
        return seed

    def _solve(self, mount_target: np.ndarray, rotation: np.ndarray, quat, seed: np.ndarray
               ) -> np.ndarray:
        q = seed
        for _ in range(self.max_ik_repeats):
            self._set_joints(q)
            answer = pybullet.calculateInverseKinematics(
                self._robot, self._tool_link, mount_target.tolist(), quat,
                maxNumIterations=100, residualThreshold=1e-8, physicsClientId=self._client)
            q = np.array([answer[slot] for slot in self._ik_slots])
            self._set_joints(q)
            position, achieved = self._mount_pose()
            if (np.linalg.norm(position - mount_target) < self._converged_m
                    and _rotation_angle(achieved, rotation) < 1e-4):
                break
        return q

    def _nearest_turns(self, q: np.ndarray, reference: np.ndarray) -> np.ndarray:
        # Every arm joint is revolute, so q and q + 2*k*pi give the same pose: take the
        # turn within limits closest to the reference (or the closest one if none fits).
        result = q.copy()
        low, high = self.limits.position_min, self.limits.position_max
        for j in range(self._num_arm):
            candidates = q[j] + 2 * np.pi * np.arange(-2, 3)
            inside = candidates[(candidates >= low[j]) & (candidates <= high[j])]
            pool = inside if inside.size else candidates
            result[j] = pool[np.argmin(np.abs(pool - reference[j]))]
        return result

    def _problems(self, q: np.ndarray, target: np.ndarray, rotation: np.ndarray) -> List[str]:
        problems = []
        pose = self.fk(q)
        error_m = float(np.linalg.norm(pose[:3, 3] - target))
        if error_m > self.position_tolerance_m:
            problems.append(f'position error {error_m * 1e3:.2f} mm > '
                            f'{self.position_tolerance_m * 1e3:.2f} mm')
        angle = _rotation_angle(pose[:3, :3], rotation)
        if angle > self.orientation_tolerance_rad:
            problems.append(f'orientation error {angle:.4f} rad > '
                            f'{self.orientation_tolerance_rad:.4f} rad')
        problems.extend(joint_limit_problems(q, self.limits.position_min,
                                             self.limits.position_max,
                                             self.description.arm_joint_names))
        return problems


def joint_limit_problems(q: np.ndarray, low: np.ndarray, high: np.ndarray,
                         names: Sequence[str]) -> List[str]:
    """Human-readable position-limit violations of one configuration (empty: none)."""
    problems = []
    for j, (value, lo, hi) in enumerate(zip(q, low, high)):
        if value < lo:
            problems.append(f'joint {j + 1} ({names[j]}) at {value:.4f} rad is '
                            f'{lo - value:.4f} rad below its minimum {lo:.4f}')
        elif value > hi:
            problems.append(f'joint {j + 1} ({names[j]}) at {value:.4f} rad is '
                            f'{value - hi:.4f} rad above its maximum {hi:.4f}')
    return problems
