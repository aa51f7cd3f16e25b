"""The suction cup in pybullet, modelled as Ravens models it.

The tip is its own rigid body (a small cylinder) held on the tool mount link by a fixed
constraint, so that it collides with blocks while the URDF's fingers do not. Activating
the suction grips the block the tip touches by a second fixed constraint at the current
relative pose; releasing removes that constraint; "holding" means it exists.
"""

from typing import Iterable, Optional

import pybullet as p

from tvf_executor.robot import SuctionTool

# The tip "touches" a block closer than this (pybullet reports contacts only after a step;
# a distance query also works right after a teleport).
TOUCH_DISTANCE_M = 0.002
# Mass of the tip body: small next to the hand so that it does not load the arm, large
# enough next to a block (0.01 kg) for a stable constraint chain.
TIP_MASS_KG = 0.05
# Force limits of the constraints (N): far above what a 10 g block or the tip needs.
MOUNT_MAX_FORCE_N = 1000.0
GRIP_MAX_FORCE_N = 100.0
_TIP_RGBA = (0.15, 0.15, 0.15, 1.0)


class SuctionGripper:
    """A suction tip fixed `tool.tip_offset_m` below the mount link along the link's z axis."""

    def __init__(self, client_id: int, robot_id: int, mount_link: int, tool: SuctionTool):
        if tool.tip_length_m <= 0 or tool.tip_radius_m <= 0 or \
                tool.tip_length_m > tool.tip_offset_m:
            raise ValueError(f'suction tip needs 0 < length <= offset and radius > 0, got {tool}')
        self._client = client_id
        self._robot = robot_id
        self._mount = mount_link
        self.tool = tool
        # The cylinder's centre sits half its length above the tip point.
        self._centre_in_mount = (0.0, 0.0, tool.tip_offset_m - 0.5 * tool.tip_length_m)
        collision = p.createCollisionShape(
            p.GEOM_CYLINDER, radius=tool.tip_radius_m, height=tool.tip_length_m,
            physicsClientId=client_id)
        visual = p.createVisualShape(
            p.GEOM_CYLINDER, radius=tool.tip_radius_m, length=tool.tip_length_m,
            rgbaColor=_TIP_RGBA, physicsClientId=client_id)
        position, orientation = self._centre_pose_from_mount()
        self.tip_id = p.createMultiBody(
            baseMass=TIP_MASS_KG, baseCollisionShapeIndex=collision,
            baseVisualShapeIndex=visual, basePosition=position, baseOrientation=orientation,
            physicsClientId=client_id)
        for link in range(-1, p.getNumJoints(robot_id, physicsClientId=client_id)):
            p.setCollisionFilterPair(robot_id, self.tip_id, link, -1, enableCollision=0,
                                     physicsClientId=client_id)
        # A constraint's parent frame is given in the parent link's inertial (COM) frame.
        inertial = p.getDynamicsInfo(robot_id, mount_link, physicsClientId=client_id)[3:5]
        link_in_com = p.invertTransform(*inertial)
        centre_in_com, orientation_in_com = p.multiplyTransforms(
            *link_in_com, self._centre_in_mount, (0, 0, 0, 1))
        self._mount_constraint = p.createConstraint(
            robot_id, mount_link, self.tip_id, -1, p.JOINT_FIXED, jointAxis=(0, 0, 0),
            parentFramePosition=centre_in_com, childFramePosition=(0, 0, 0),
            parentFrameOrientation=orientation_in_com, childFrameOrientation=(0, 0, 0, 1),
            physicsClientId=client_id)
        p.changeConstraint(self._mount_constraint, maxForce=MOUNT_MAX_FORCE_N,
                           physicsClientId=client_id)
        self._grip_constraint: Optional[int] = None
        self._held: Optional[int] = None

    def _centre_pose_from_mount(self):
        state = p.getLinkState(self._robot, self._mount, computeForwardKinematics=True,
                               physicsClientId=self._client)
        return p.multiplyTransforms(state[4], state[5], self._centre_in_mount, (0, 0, 0, 1))

    def tip_point(self):
        """(x, y, z) of the tip point (the cylinder's lower end) in the base frame."""
        position, orientation = p.getBasePositionAndOrientation(
            self.tip_id, physicsClientId=self._client)
        point, _ = p.multiplyTransforms(position, orientation,
                                        (0.0, 0.0, 0.5 * self.tool.tip_length_m), (0, 0, 0, 1))
        return point

    def snap_to_mount(self) -> None:
        """Put the tip back on the mount link at rest (after the arm's joints were reset)."""
        position, orientation = self._centre_pose_from_mount()
        p.resetBasePositionAndOrientation(self.tip_id, position, orientation,
                                          physicsClientId=self._client)
        p.resetBaseVelocity(self.tip_id, (0, 0, 0), (0, 0, 0), physicsClientId=self._client)

    @property
    def holding(self) -> bool:
        return self._grip_constraint is not None

    @property
    def held_body(self) -> Optional[int]:
        return self._held

    def touching(self, candidates: Iterable[int]) -> Optional[int]:
        """The candidate body nearest the tip among those it touches, or None."""
        best, best_distance = None, None
        for body in candidates:
            points = p.getClosestPoints(self.tip_id, body, TOUCH_DISTANCE_M,
                                        physicsClientId=self._client)
            for point in points:
                if best_distance is None or point[8] < best_distance:
                    best, best_distance = body, point[8]
        return best

    def activate(self, candidates: Iterable[int]) -> bool:
        """Grip the touched candidate at its current pose relative to the tip; True if held."""
        if self.holding:
            return True
        body = self.touching(candidates)
        if body is None:
            return False
        tip_position, tip_orientation = p.getBasePositionAndOrientation(
            self.tip_id, physicsClientId=self._client)
        body_position, body_orientation = p.getBasePositionAndOrientation(
            body, physicsClientId=self._client)
        inverse_position, inverse_orientation = p.invertTransform(tip_position, tip_orientation)
        relative_position, relative_orientation = p.multiplyTransforms(
            inverse_position, inverse_orientation, body_position, body_orientation)
        self._grip_constraint = p.createConstraint(
            self.tip_id, -1, body, -1, p.JOINT_FIXED, jointAxis=(0, 0, 0),
            parentFramePosition=relative_position, childFramePosition=(0, 0, 0),
            parentFrameOrientation=relative_orientation,
            childFrameOrientation=(0, 0, 0, 1), physicsClientId=self._client)
        p.changeConstraint(self._grip_constraint, maxForce=GRIP_MAX_FORCE_N,
                           physicsClientId=self._client)
        self._held = body
        return True

    def release(self) -> None:
        if self._grip_constraint is not None:
            p.removeConstraint(self._grip_constraint, physicsClientId=self._client)
        self._grip_constraint = None
        self._held = None

    def forget(self, body: int) -> None:
        """Drop the grip bookkeeping of a body that is about to be removed from the world."""
        if self._held == body:
            self.release()
