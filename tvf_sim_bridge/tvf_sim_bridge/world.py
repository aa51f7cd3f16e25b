"""The pybullet world of the TVF block tasks: table, Panda with a suction tip, stand, blocks.

One `SimWorld` owns one pybullet DIRECT client (every call passes its id) and is
deterministic for a seed: the same task and the same `np.random.Generator` state give the
same scene and the same outcomes. The table top is z = 0 of the base frame: the pybullet
model's panda_link0, named on the wire as the chosen arm names it (fer_link0 for the Panda,
fr3_link0 for the FR3: tvf_perception.workspace.load_robot_frames); a camera on the arm's
hand frame (fer_hand, fr3_hand) rides on the model's tool mount link (panda_hand).

Two ways to act on the world:
- `pick_and_place(action)`, the data-generation primitive, moves a block without the arm;
- the robot-facing calls (`set_joint_targets`, `step`, `suction_on`, `suction_off`) drive
  the arm and the suction tip physically, for the ROS bridge and the executor.
Perception is the real pipeline: `observe()` renders the calibrated sim cameras and fuses
them with the same `fuse_views` and background filter the real cell uses. With a
`sensor_model` (tvf_sim_bridge.sensor_model; off by default) each camera renders from its
mounted pose (calibration plus its calibration error) and its images get a real camera's
noise, holes and quantisation, while perception still sees the calibration file's camera.
The faults of a view are drawn from the stream of its `noise_key` (the scene as sampled at
the last reset, the kinematic moves and the grasp attempts since) and its camera: two runs of
the same episode that reach the same state draw the same faults however many captures each
renders (common random numbers: a comparison of two ways to run a policy, such as the ROS
graph and tvf-evaluate, then measures them, not the draws), while a grasp retried on an
unchanged scene sees new ones.
"""

from dataclasses import dataclass, replace
import math
import os
from typing import List, Optional, Sequence, Tuple, Union
import zlib

import numpy as np
import pybullet as p
import pybullet_data

from tvf_executor.robot import load_robot_description, RobotDescription
from tvf_perception.calibration_check import (CameraCheck, check_views, refine_camera,
                                              SelfCheckConfig, WARN)
from tvf_perception.camera import CameraModel
from tvf_perception.fusion import (BackgroundFilter, CameraView, fuse_views, FusedHeightmap,
                                   load_background_filter, load_robust_fusion, RobustFusionConfig)
from tvf_perception.temporal_filter import (load_temporal_filter, TemporalDepthFilter,
                                            TemporalFilterConfig)
from tvf_perception.workspace import (BLOCK_SIZE_M, load_robot_frames, load_workspace,
                                      moved_pose, PickPlace, Pose2D, Workspace, wrap_angle)
from tvf_sim_bridge.metrics import PlacementScore, score_placement
from tvf_sim_bridge.scene import sample_scene
from tvf_sim_bridge.sensor_model import SensorModel, SensorModelConfig
from tvf_sim_bridge.sim_cameras import (check_renderable, load_sim_cameras, render_rgbd,
                                        workspace_window)
from tvf_sim_bridge.suction import SuctionGripper
from tvf_sim_bridge.tasks import (BLOCK_FRICTION, BLOCK_MASS_KG, stand_tiles_in_world,
                                  targets_in_world, TaskSpec, TILE_SIZE_M)

TIME_STEP_S = 1.0 / 240.0
GRAVITY_M_S2 = -9.81
PANDA_URDF = os.path.join('franka_panda', 'panda.urdf')
PANDA_FINGER_LINKS = ('panda_leftfinger', 'panda_rightfinger')
# The simulated arm is the pybullet Panda; either shipped description (its joint names and
# limits) can drive it (SimWorld's `robot`, the sim bridge's `robot` parameter).
SIM_ROBOT = 'panda'

TABLE_RGBA = (0.80, 0.74, 0.62, 1.0)
STAND_RGBA = (0.45, 0.47, 0.50, 1.0)
BLOCK_RGBA = (0.9, 0.1, 0.1, 1.0)
ROBOT_RGBA = (0.85, 0.85, 0.87, 1.0)
# The table is a thin static box whose top is z = 0, large enough to fill the camera views.
TABLE_HALF_EXTENTS_M = (1.5, 1.5, 0.01)
# The rendered table top sits this far above z = 0. Depth-buffer rounding scatters table
# points about +-10 um around their true height and the fusion drops every point below the
# workspace floor, which left about 1 % of the cells unseen; 0.1 mm lifts them all above it
# and stays far below the background filter's height threshold.
TABLE_VISUAL_LIFT_M = 1e-4

# Blocks are spawned this far above their resting height, then physics settles them.
SPAWN_LIFT_M = 0.001
RESET_SETTLE_STEPS = 24
# pick_and_place releases a block this far above the highest surface under its footprint
# and then steps physics until every block is at rest, for at most SETTLE_MAX_STEPS.
RELEASE_LIFT_M = 0.005
SETTLE_MIN_STEPS = 12
SETTLE_MAX_STEPS = 120
SETTLE_CHECK_EVERY = 6
SETTLE_LINEAR_SPEED_M_S = 1e-3
SETTLE_ANGULAR_SPEED_RAD_S = 1e-2
# Raycasts: from above the workspace down to just below the table; a footprint is probed on
# a FOOTPRINT_GRID x FOOTPRINT_GRID grid inset from the block's edges.
RAY_START_ABOVE_M = 0.2
RAY_END_Z_M = -0.005
FOOTPRINT_GRID = 5
FOOTPRINT_INSET_M = 0.001
# Where a carried block waits, out of every ray's way, while its release height is probed.
_PARKING_POSITION = (0.0, 0.0, -10.0)


@dataclass(frozen=True)
class PickPlaceOutcome:
    """What a pick-and-place did: whether the suction gripped a block, which one, why not."""

    picked: bool
    block_index: Optional[int]
    message: str


def _yaw_quaternion(yaw: float):
    return (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))


class SimWorld:
    """pybullet world of the block tasks; see the module docstring. Use as a context manager
    or call `close()`."""

    def __init__(self, workspace: Workspace = None, cameras: Sequence[CameraModel] = None,
                 with_robot: bool = True, background: BackgroundFilter = None,
                 robot: str = SIM_ROBOT,
                 sensor_model: Optional[SensorModelConfig] = None,
                 robust: Union[RobustFusionConfig, None, str] = 'config'):
        """`robust`: the fusion's RobustFusionConfig, None for the exact max-height fusion,
        or 'config' (default) for what tvf_perception's perception.yaml says."""
        self._robot_name = robot
        self.frames = load_robot_frames(robot)
        self.workspace = workspace if workspace is not None else load_workspace(robot=robot)
        self.cameras: List[CameraModel] = list(cameras) if cameras is not None \
            else load_sim_cameras()
        if not self.cameras:
            raise ValueError('SimWorld needs at least one camera, got an empty list')
        for camera in self.cameras:
            check_renderable(camera)
        self.background = background if background is not None else load_background_filter()
        if isinstance(robust, str) and robust == 'config':
            robust = load_robust_fusion()
        if robust is not None and not isinstance(robust, RobustFusionConfig):
            raise ValueError(f"robust must be a RobustFusionConfig, None or 'config', got "
                             f'{robust!r}')
        self.robust: Optional[RobustFusionConfig] = robust
        self.temporal: TemporalFilterConfig = load_temporal_filter()
        if sensor_model is not None and not isinstance(sensor_model, SensorModelConfig):
            raise ValueError(f'sensor_model must be a SensorModelConfig or None, got '
                             f'{type(sensor_model).__name__}')
        self.sensor: Optional[SensorModel] = None
        if sensor_model is not None:
            self.sensor = SensorModel(sensor_model)
            self.sensor.check_cameras([camera.name for camera in self.cameras])
        # Where each camera really is (its calibration moved by the sensor model's mounting
        # error), kept when the calibration is refined (refine_calibration).
        self._mounted: List[CameraModel] = [
            camera if self.sensor is None else self.sensor.render_camera(camera)
            for camera in self.cameras]
        self.robot: Optional[RobotDescription] = None
        self.client_id = p.connect(p.DIRECT)
        self.spec: Optional[TaskSpec] = None
        self.stand_pose: Optional[Pose2D] = None
        self._stand_ids: List[int] = []
        self._block_ids: List[int] = []
        self._robot_id: Optional[int] = None
        self._suction: Optional[SuctionGripper] = None
        self._scene_id, self._kinematic_moves, self._grasp_attempts = 0, 0, 0
        try:
            self._build_static_world(with_robot)
            self._camera_parents = [self._camera_parent_link(camera) for camera in self.cameras]
        except BaseException:
            self.close()
            raise

    # --- construction -----------------------------------------------------------------
    def _build_static_world(self, with_robot: bool) -> None:
        client = self.client_id
        p.setTimeStep(TIME_STEP_S, physicsClientId=client)
        p.setGravity(0.0, 0.0, GRAVITY_M_S2, physicsClientId=client)
        # Contacts solved in a sorted order, not in the order of the broadphase's pair cache,
        # which keeps the bodies removed by earlier resets: an episode then plays out the
        # same whatever episodes ran before it in the process.
        p.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=client)
        self._table_id = p.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=p.createCollisionShape(
                p.GEOM_BOX, halfExtents=TABLE_HALF_EXTENTS_M, physicsClientId=client),
            baseVisualShapeIndex=p.createVisualShape(
                p.GEOM_BOX, halfExtents=TABLE_HALF_EXTENTS_M, rgbaColor=TABLE_RGBA,
                visualFramePosition=(0.0, 0.0, TABLE_VISUAL_LIFT_M), physicsClientId=client),
            basePosition=(0.0, 0.0, -TABLE_HALF_EXTENTS_M[2]), physicsClientId=client)
        half_block = 0.5 * BLOCK_SIZE_M
        self._block_collision = p.createCollisionShape(
            p.GEOM_BOX, halfExtents=(half_block,) * 3, physicsClientId=client)
        self._block_visual = p.createVisualShape(
            p.GEOM_BOX, halfExtents=(half_block,) * 3, rgbaColor=BLOCK_RGBA,
            physicsClientId=client)
        tile_half = tuple(0.5 * s for s in TILE_SIZE_M)
        self._tile_collision = p.createCollisionShape(
            p.GEOM_BOX, halfExtents=tile_half, physicsClientId=client)
        self._tile_visual = p.createVisualShape(
            p.GEOM_BOX, halfExtents=tile_half, rgbaColor=STAND_RGBA, physicsClientId=client)
        if with_robot:
            self._load_robot()

    def _load_robot(self) -> None:
        client = self.client_id
        self.robot = load_robot_description(robot=self._robot_name)
        self._robot_id = p.loadURDF(
            os.path.join(pybullet_data.getDataPath(), PANDA_URDF), basePosition=(0, 0, 0),
            useFixedBase=True, flags=p.URDF_IGNORE_VISUAL_SHAPES, physicsClientId=client)
        names = {}
        for joint in range(p.getNumJoints(self._robot_id, physicsClientId=client)):
            info = p.getJointInfo(self._robot_id, joint, physicsClientId=client)
            names[info[1].decode()] = joint
            names[info[12].decode()] = joint  # link names share the joint's index
        missing = [n for n in self.robot.model_joint_names + (self.robot.tool_mount_link,)
                   + PANDA_FINGER_LINKS if n not in names]
        if missing:
            raise ValueError(f'{PANDA_URDF}: robot description names {missing} that the URDF '
                             f'does not have')
        self._link_index = dict(names)
        base_name = p.getBodyInfo(self._robot_id, physicsClientId=client)[0].decode()
        self._link_index[base_name] = -1
        self._arm_joints = [names[n] for n in self.robot.model_joint_names]
        self._finger_joints = [names[n] for n in PANDA_FINGER_LINKS]
        self._arm_max_force = [p.getJointInfo(self._robot_id, j, physicsClientId=client)[10]
                               for j in self._arm_joints]
        for finger in self._finger_joints:
            # The suction tip is the tool: the fingers touch nothing.
            p.setCollisionFilterGroupMask(self._robot_id, finger, 0, 0, physicsClientId=client)
        self._robot_visuals = self._build_robot_visuals()
        self._suction = SuctionGripper(client, self._robot_id,
                                       names[self.robot.tool_mount_link],
                                       self.robot.suction_tool)
        self._go_home()

    def _build_robot_visuals(self) -> List[tuple]:
        """Visual-only stand-ins of the arm's links, drawn with the collision meshes.

        The URDF's visual meshes hold about 100k triangles, which made the tiny renderer
        three times slower than the whole rest of the scene; the collision meshes (about 3k
        triangles) show the same silhouette to the cameras. Returns (link, body) pairs; the
        bodies follow their links in `_sync_robot_visuals`.
        """
        client = self.client_id
        pairs = []
        for link in range(-1, p.getNumJoints(self._robot_id, physicsClientId=client)):
            shapes = [shape for shape in p.getCollisionShapeData(
                self._robot_id, link, physicsClientId=client) if shape[2] == p.GEOM_MESH]
            if not shapes:
                continue
            visual = p.createVisualShapeArray(
                shapeTypes=[p.GEOM_MESH] * len(shapes),
                fileNames=[shape[4].decode() if isinstance(shape[4], bytes) else shape[4]
                           for shape in shapes],
                meshScales=[shape[3] for shape in shapes],
                visualFramePositions=[shape[5] for shape in shapes],
                visualFrameOrientations=[shape[6] for shape in shapes],
                rgbaColors=[ROBOT_RGBA] * len(shapes), physicsClientId=client)
            body = p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=-1,
                                     baseVisualShapeIndex=visual, physicsClientId=client)
            pairs.append((link, body))
        self._sync_robot_visuals(pairs)
        return pairs

    def _sync_robot_visuals(self, pairs: Sequence[tuple] = None) -> None:
        client = self.client_id
        for link, body in (self._robot_visuals if pairs is None else pairs):
            if link < 0:
                position, orientation = p.getBasePositionAndOrientation(
                    self._robot_id, physicsClientId=client)
            else:
                # The collision frames are given relative to the link's inertial frame.
                position, orientation = p.getLinkState(
                    self._robot_id, link, computeForwardKinematics=True,
                    physicsClientId=client)[:2]
            p.resetBasePositionAndOrientation(body, position, orientation,
                                              physicsClientId=client)

    def _camera_parent_link(self, camera: CameraModel) -> Optional[int]:
        """None for a camera fixed in the base frame, else the robot link it rides on."""
        if camera.parent_frame == self.workspace.frame_id:
            return None
        # The arm's hand frame on the wire is the model's tool mount link; the model's own
        # link names serve too (simulator-only camera files).
        if self._robot_id is not None:
            link = self.robot.tool_mount_link if camera.parent_frame == self.frames.hand_frame \
                else camera.parent_frame
            if link in self._link_index:
                return self._link_index[link]
        raise ValueError(f'camera {camera.name!r}: parent frame {camera.parent_frame!r} is '
                         f'neither the base frame {self.workspace.frame_id!r} nor the hand '
                         f'frame {self.frames.hand_frame!r} of robot {self._robot_name!r}')

    def _go_home(self) -> None:
        client = self.client_id
        self._suction.release()
        for joint, q in zip(self._arm_joints, self.robot.home_joint_positions):
            p.resetJointState(self._robot_id, joint, float(q), 0.0, physicsClientId=client)
        for finger in self._finger_joints:
            p.resetJointState(self._robot_id, finger, 0.0, 0.0, physicsClientId=client)
        p.setJointMotorControlArray(self._robot_id, self._finger_joints, p.POSITION_CONTROL,
                                    targetPositions=[0.0, 0.0], physicsClientId=client)
        self.set_joint_targets(self.robot.home_joint_positions)
        self._suction.snap_to_mount()

    # --- scene ------------------------------------------------------------------------
    def reset(self, spec: TaskSpec, rng: np.random.Generator) -> None:
        """A new scene of `spec`: the stand, then each block at a random collision-free pose.

        The table and the robot stay loaded (the arm goes back home); only the stand and
        the blocks are replaced. Physics then settles the blocks briefly.
        """
        if not isinstance(spec, TaskSpec):
            raise ValueError(f'reset needs a TaskSpec, got {type(spec).__name__}')
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f'reset needs an np.random.Generator, got {type(rng).__name__}')
        stand_pose, block_poses = sample_scene(spec, self.workspace, rng)
        sampled = np.array([pose.as_array() for pose in (stand_pose, *block_poses)])
        self._scene_id = zlib.crc32(spec.name.encode() + sampled.tobytes())
        self._kinematic_moves, self._grasp_attempts = 0, 0
        client = self.client_id
        if self._suction is not None:
            self._go_home()
        for body in self._stand_ids + self._block_ids:
            p.removeBody(body, physicsClientId=client)
        self.spec, self.stand_pose = spec, stand_pose
        self._stand_ids = []
        for x, y, z, yaw in stand_tiles_in_world(spec, stand_pose):
            self._stand_ids.append(p.createMultiBody(
                baseMass=0.0, baseCollisionShapeIndex=self._tile_collision,
                baseVisualShapeIndex=self._tile_visual, basePosition=(x, y, z),
                baseOrientation=_yaw_quaternion(yaw), physicsClientId=client))
        self._block_ids = []
        rest_z = 0.5 * BLOCK_SIZE_M + SPAWN_LIFT_M
        for pose in block_poses:
            block = p.createMultiBody(
                baseMass=BLOCK_MASS_KG, baseCollisionShapeIndex=self._block_collision,
                baseVisualShapeIndex=self._block_visual, basePosition=(pose.x, pose.y, rest_z),
                baseOrientation=_yaw_quaternion(pose.yaw), physicsClientId=client)
            p.changeDynamics(block, -1, lateralFriction=BLOCK_FRICTION,
                             physicsClientId=client)
            self._block_ids.append(block)
        self.step(RESET_SETTLE_STEPS)

    def _require_scene(self) -> None:
        if self.spec is None:
            raise RuntimeError('the world has no scene yet: call reset(spec, rng) first')

    def block_poses(self) -> np.ndarray:
        """(N, 4) block centres x, y, z and yaw (from the quaternion, wrapped to [-pi, pi))."""
        self._require_scene()
        poses = np.empty((len(self._block_ids), 4), dtype=np.float64)
        for row, block in enumerate(self._block_ids):
            position, orientation = p.getBasePositionAndOrientation(
                block, physicsClientId=self.client_id)
            poses[row, :3] = position
            poses[row, 3] = p.getEulerFromQuaternion(orientation)[2]
        poses[:, 3] = wrap_angle(poses[:, 3])
        return poses

    def target_poses(self) -> np.ndarray:
        self._require_scene()
        return targets_in_world(self.spec, self.stand_pose)

    def stand_tile_poses(self) -> np.ndarray:
        self._require_scene()
        return stand_tiles_in_world(self.spec, self.stand_pose)

    def score(self) -> PlacementScore:
        return score_placement(self.block_poses(), self.target_poses())

    @property
    def block_ids(self) -> tuple:
        """pybullet body ids of the blocks, in block index order."""
        return tuple(self._block_ids)

    # --- perception -------------------------------------------------------------------
    @property
    def observation_frames(self) -> int:
        """Frames per camera view of an observation: the perception config's temporal
        window with a sensor model (a live camera's frames of the scene at rest), else 1
        (an exact render needs no filtering)."""
        return self.temporal.frames if self.sensor is not None else 1

    @property
    def noise_key(self) -> Tuple[int, int, int]:
        """What the sensor model's faults of a view of the scene as it stands are drawn from
        (with the camera): the scene sampled at the last reset, the kinematic moves
        (pick_and_place) and the grasp attempts (suction_on while holding nothing) since."""
        return self._scene_id, self._kinematic_moves, self._grasp_attempts

    def render_views(self, workspace_only: bool = False, frames: int = 1) -> List[CameraView]:
        """One RGB-D capture per camera, each camera's pose resolved into the base frame.

        With `workspace_only`, each camera renders only the window of pixels that can see
        the workspace box (the rest: colour 0, depth NaN); the heightmap is the same. With a
        sensor model and `frames` > 1, each camera takes that many frames of the scene at
        rest (one render, the sensor's faults drawn anew per frame) through the temporal
        filter of the perception config, as the perception node does with a live camera.
        """
        return [self.render_view(index, workspace_only, frames)
                for index in range(len(self.cameras))]

    def render_view(self, index: int, workspace_only: bool = False,
                    frames: int = 1) -> CameraView:
        """The capture of camera `index` alone (render_views); rendering the cameras one
        by one in order gives what render_views gives for a scene that did not change."""
        return self.sensor_view(self.render_exact_view(index, workspace_only), frames)

    def render_exact_view(self, index: int, workspace_only: bool = False) -> CameraView:
        """Camera `index`'s exact render of the scene as it stands, from where the camera
        is mounted, carrying its calibration's camera (render_view without the sensor's
        faults: the part that needs the scene)."""
        if self._robot_id is not None:
            self._sync_robot_visuals()
        camera, parent = self.cameras[index], self._camera_parents[index]
        # The sensor model's mounting error moves the pose the camera renders from;
        # the view still carries the calibration's camera, as on a real cell.
        mounted = self._mounted[index]
        if parent is not None:
            state = p.getLinkState(self._robot_id, parent, computeForwardKinematics=True,
                                   physicsClientId=self.client_id)
            parent_in_base = np.eye(4)
            parent_in_base[:3, :3] = np.reshape(p.getMatrixFromQuaternion(state[5]), (3, 3))
            parent_in_base[:3, 3] = state[4]
            camera = camera.with_parent_pose(parent_in_base, self.workspace.frame_id)
            mounted = mounted.with_parent_pose(parent_in_base, self.workspace.frame_id)
        window = workspace_window(mounted, self.workspace) if workspace_only else None
        color, depth_m = render_rgbd(self.client_id, mounted, window)
        return CameraView(camera=camera, color=color, depth_m=depth_m)

    def sensor_view(self, exact: CameraView, frames: int = 1,
                    noise_key: Optional[Tuple[int, int, int]] = None) -> CameraView:
        """An exact view (render_exact_view) as the sensor model's camera delivers it: with
        `frames` > 1, the temporal filter over that many frames, the faults drawn anew per
        frame from the stream of `noise_key` (the world's noise_key when the scene was
        rendered; default: as it stands) and the camera; the view itself without a sensor
        model. Needs no scene: a caller may let physics run meanwhile."""
        if self.sensor is None:
            return exact
        key = self.noise_key if noise_key is None else noise_key
        self.sensor.reseed((*key, zlib.crc32(exact.camera.name.encode())))
        depth_range = exact.camera.depth_range_m
        temporal = TemporalDepthFilter(replace(self.temporal, frames=frames))
        for _ in range(frames):
            temporal.add(*self.sensor.apply(exact.color, exact.depth_m, depth_range),
                         depth_range)
        color, depth_m = temporal.result()
        return CameraView(camera=exact.camera, color=color, depth_m=depth_m)

    def refine_calibration(self, config: SelfCheckConfig = SelfCheckConfig()
                           ) -> List[CameraCheck]:
        """What the perception node's refine service does, on the scene as it stands: check
        every camera (against the table, and against each other on the blocks) and replace
        the calibration of each camera that warns by its refined one; the cameras stay
        mounted where they are. Returns the checks made before the refinement."""
        views = self.render_views(workspace_only=True, frames=self.observation_frames)
        checks = check_views(views, self.workspace, config)
        for index, check in enumerate(checks):
            if check.level == WARN and self._camera_parents[index] is None:
                self.cameras[index] = refine_camera(self.cameras[index], check,
                                                    self.workspace.frame_id)
        return checks

    def observe(self) -> FusedHeightmap:
        """The fused top-down observation, through the same fusion and background filter as
        the real cell (rendering only the pixels that see the workspace)."""
        return fuse_views(self.render_views(workspace_only=True,
                                            frames=self.observation_frames),
                          self.workspace, self.background, self.robust)

    # --- data-generation primitive ----------------------------------------------------
    def _top_hits(self, points_xy: np.ndarray) -> List[tuple]:
        """(body id, hit z) of the first body straight down at each (x, y); body -1 = none."""
        top = self.workspace.z_max + RAY_START_ABOVE_M
        starts = [(float(x), float(y), top) for x, y in points_xy]
        ends = [(float(x), float(y), RAY_END_Z_M) for x, y in points_xy]
        hits = p.rayTestBatch(starts, ends, physicsClientId=self.client_id)
        return [(hit[0], hit[3][2]) for hit in hits]

    def pick_and_place(self, action: PickPlace) -> PickPlaceOutcome:
        """Move the block under `action.pick` rigidly by T_place * inv(T_pick), then let it
        settle.

        Kinematic: the carry. The block under the suction point (the topmost body straight
        below the pick point, found by a raycast) is lifted out of the scene and set down
        at its transformed pose, its bottom RELEASE_LIFT_M above the highest surface under
        its new footprint; the arm stays at home. Physical: everything after the release:
        the short drop, contacts, stacking on other blocks, sliding or toppling off an
        unsupported place, and the settling of every block, stepped until all are at rest
        (at most SETTLE_MAX_STEPS). A pick that finds no block, or a pick or place outside
        the workspace, moves nothing and returns picked=False with the reason.
        """
        self._require_scene()
        if not isinstance(action, PickPlace):
            raise ValueError(f'pick_and_place needs a PickPlace, got {type(action).__name__}')
        values = np.concatenate([action.pick.as_array(), action.place.as_array()])
        if not np.all(np.isfinite(values)):
            raise ValueError(f'pick_and_place needs finite poses, got {action}')
        for name, pose in (('pick', action.pick), ('place', action.place)):
            if not self.workspace.contains(pose.x, pose.y):
                return PickPlaceOutcome(False, None, f'{name} ({pose.x:.3f}, {pose.y:.3f}) is '
                                        f'outside the workspace')
        if self._suction is not None and self._suction.holding:
            return PickPlaceOutcome(False, None, 'the suction tip already holds a block; '
                                    'call suction_off() first')
        body, _ = self._top_hits(np.array([[action.pick.x, action.pick.y]]))[0]
        if body not in self._block_ids:
            what = 'nothing' if body < 0 else 'the stand' if body in self._stand_ids \
                else 'the table' if body == self._table_id else 'the robot'
            return PickPlaceOutcome(False, None, f'no block under the pick point '
                                    f'({action.pick.x:.3f}, {action.pick.y:.3f}): it hits {what}')
        index = self._block_ids.index(body)
        self._kinematic_moves += 1
        client = self.client_id
        position, orientation = p.getBasePositionAndOrientation(body, physicsClientId=client)

        # Rigid SE(2) motion T_place * inv(T_pick) of the block's centre, and the same turn
        # about the vertical applied to its full orientation.
        moved = moved_pose(action, Pose2D(position[0], position[1], 0.0))
        new_x, new_y = moved.x, moved.y
        turn = action.place.yaw - action.pick.yaw
        _, new_orientation = p.multiplyTransforms((0, 0, 0), _yaw_quaternion(turn),
                                                  (0, 0, 0), orientation)
        rotation = np.reshape(p.getMatrixFromQuaternion(new_orientation), (3, 3))

        # Probe the surfaces under the new footprint with the carried block out of the way.
        half = 0.5 * BLOCK_SIZE_M
        corners = np.array([[sx, sy, sz] for sx in (-half, half) for sy in (-half, half)
                            for sz in (-half, half)]) @ rotation.T
        bottom_below_centre = -corners[:, 2].min()
        bottom = corners[corners[:, 2] <= corners[:, 2].min() + 1e-9]
        grid = np.linspace(-half + FOOTPRINT_INSET_M, half - FOOTPRINT_INSET_M, FOOTPRINT_GRID)
        local = np.array([[gx, gy, -half] for gx in grid for gy in grid])
        probes = local @ rotation.T
        if len(bottom) < 4:
            # A tilted block: probe its lowest corners too.
            probes = np.concatenate([probes, corners])
        p.resetBasePositionAndOrientation(body, _PARKING_POSITION, orientation,
                                          physicsClientId=client)
        hits = self._top_hits(probes[:, :2] + np.array([new_x, new_y]))
        surface_z = max(max(z for hit_body, z in hits if hit_body >= 0), 0.0)
        new_z = surface_z + RELEASE_LIFT_M + bottom_below_centre
        p.resetBasePositionAndOrientation(body, (new_x, new_y, new_z), new_orientation,
                                          physicsClientId=client)
        p.resetBaseVelocity(body, (0, 0, 0), (0, 0, 0), physicsClientId=client)
        self.settle()
        return PickPlaceOutcome(True, index, '')

    def settle(self, max_steps: int = SETTLE_MAX_STEPS) -> int:
        """Step physics until every block is at rest (or `max_steps`); returns the steps."""
        steps = 0
        while steps < max_steps:
            chunk = min(SETTLE_CHECK_EVERY, max_steps - steps)
            self.step(chunk)
            steps += chunk
            if steps >= SETTLE_MIN_STEPS and self._blocks_at_rest():
                break
        return steps

    def _blocks_at_rest(self) -> bool:
        for block in self._block_ids:
            linear, angular = p.getBaseVelocity(block, physicsClientId=self.client_id)
            if np.linalg.norm(linear) >= SETTLE_LINEAR_SPEED_M_S or \
                    np.linalg.norm(angular) >= SETTLE_ANGULAR_SPEED_RAD_S:
                return False
        return True

    # --- robot-facing -----------------------------------------------------------------
    @property
    def has_robot(self) -> bool:
        """Whether this world has the arm and its suction tip (with_robot=True)."""
        return self._robot_id is not None

    def _require_robot(self) -> None:
        if self._robot_id is None:
            raise RuntimeError('this SimWorld was made with with_robot=False: it has no arm '
                               'and no suction tip')

    @property
    def joint_names(self) -> tuple:
        self._require_robot()
        return self.robot.arm_joint_names

    def joint_positions(self) -> np.ndarray:
        """(7,) arm joint positions in rad."""
        self._require_robot()
        states = p.getJointStates(self._robot_id, self._arm_joints,
                                  physicsClientId=self.client_id)
        return np.array([state[0] for state in states], dtype=np.float64)

    def set_joint_targets(self, q, velocities=None) -> None:
        """Position-control targets (rad) for the 7 arm joints, reached by stepping.

        `velocities` (rad/s), when given, is fed forward so the arm tracks a moving
        trajectory setpoint instead of lagging behind it.
        """
        self._require_robot()
        q = np.asarray(q, dtype=np.float64)
        joints = len(self._arm_joints)
        if q.shape != (joints,) or not np.all(np.isfinite(q)):
            raise ValueError(f'joint targets must be {joints} finite values, got {q.tolist()}')
        if not self.robot.joint_limits.positions_within(q):
            raise ValueError(f'joint targets {q.tolist()} lie outside the joint limits')
        extra = {}
        if velocities is not None:
            velocities = np.asarray(velocities, dtype=np.float64)
            if velocities.shape != (joints,) or not np.all(np.isfinite(velocities)):
                raise ValueError(f'joint velocities must be {joints} finite values, got '
                                 f'{velocities.tolist()}')
            extra['targetVelocities'] = velocities.tolist()
        p.setJointMotorControlArray(self._robot_id, self._arm_joints, p.POSITION_CONTROL,
                                    targetPositions=q.tolist(), forces=self._arm_max_force,
                                    physicsClientId=self.client_id, **extra)

    def step(self, n: int = 1) -> None:
        """Advance physics by `n` fixed steps of TIME_STEP_S."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f'step count must be an integer >= 0, got {n!r}')
        for _ in range(int(n)):
            p.stepSimulation(physicsClientId=self.client_id)

    def suction_tip_point(self) -> np.ndarray:
        """(3,) position of the suction tip point in the base frame."""
        self._require_robot()
        return np.array(self._suction.tip_point(), dtype=np.float64)

    def suction_on(self) -> bool:
        """Grip the block the tip touches (fixed constraint at the current relative pose)."""
        self._require_robot()
        if not self._suction.holding:
            self._grasp_attempts += 1
        return self._suction.activate(self._block_ids)

    def suction_off(self) -> None:
        self._require_robot()
        self._suction.release()

    def suction_holding(self) -> bool:
        self._require_robot()
        return self._suction.holding

    def held_block_index(self) -> Optional[int]:
        """Index of the block the suction holds, or None."""
        self._require_robot()
        held = self._suction.held_body
        return None if held is None else self._block_ids.index(held)

    # --- lifetime ---------------------------------------------------------------------
    def close(self) -> None:
        if self.client_id is not None and self.client_id >= 0:
            if p.isConnected(physicsClientId=self.client_id):
                p.disconnect(physicsClientId=self.client_id)
        self.client_id = -1

    def __enter__(self) -> 'SimWorld':
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
