"""A small in-process stand-in for a Franka arm, its trajectory controller and suction cup.

It takes trajectory_msgs/JointTrajectory like a JointTrajectoryController, follows the
samples (linear interpolation between them, `speed` times faster than real time), publishes
sensor_msgs/JointState every `period_s`, and offers the std_srvs/SetBool suction service and
the std_msgs/Bool grasp topic. Switches: `silent` (no joint states, no motion), `refuse_suction`
(the service answers success=False), `grasp_works` (whether switching on grips something).
Everything it received is recorded, in order, in `events`, with its arrival (time.monotonic)
in `arrival_s`.
"""

import threading
import time
from typing import Dict, List, Optional, Tuple

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory

from tvf_executor.robot import RobotDescription
from tvf_executor.trajectory import JointTrajectorySamples
from tvf_perception.ros_interfaces import (JOINT_STATES_TOPIC, JOINT_TRAJECTORY_TOPIC,
                                           SUCTION_GRASPED_TOPIC, SUCTION_SERVICE)

FINGER_JOINTS = ('panda_finger_joint1', 'panda_finger_joint2')


def samples_from_trajectory(message: JointTrajectory, joint_names) -> JointTrajectorySamples:
    """The samples a JointTrajectory carries, columns in `joint_names` order (independent of
    the executor's own conversion)."""
    order = [list(message.joint_names).index(name) for name in joint_names]
    times = [point.time_from_start.sec + 1e-9 * point.time_from_start.nanosec
             for point in message.points]

    def column(field: str) -> np.ndarray:
        return np.array([[getattr(point, field)[j] for j in order] for point in message.points])

    return JointTrajectorySamples(np.array(times), column('positions'), column('velocities'),
                                  column('accelerations'))


class FakePanda(Node):

    def __init__(self, description: RobotDescription, speed: float = 1.0,
                 period_s: float = 0.02, offer_suction: bool = True, **kwargs):
        super().__init__('fake_panda', **kwargs)
        self.joint_names = description.arm_joint_names
        self.speed = float(speed)
        self.silent = False
        self.refuse_suction = False
        self.grasp_works = True
        self.suction_on = False
        # Seconds each of the next suction calls takes to answer (a busy server), in order.
        self.suction_delays: List[float] = []
        self.events: List[Tuple[str, object]] = []
        self.arrival_s: List[float] = []
        # Arm positions of every joint-state message, by its stamp (sec, nanosec).
        self.published: Dict[Tuple[int, int], np.ndarray] = {}
        self._lock = threading.Lock()
        self._positions = description.home_joint_positions.copy()
        self._ticks = 0
        self._active: Optional[Tuple[JointTrajectorySamples, float]] = None
        self._state_publisher = self.create_publisher(JointState, JOINT_STATES_TOPIC, 10)
        self._grasp_publisher = self.create_publisher(Bool, SUCTION_GRASPED_TOPIC, 10)
        self.trajectory_topic = JOINT_TRAJECTORY_TOPIC.format(robot_type=description.robot_type)
        self.create_subscription(JointTrajectory, self.trajectory_topic, self._on_trajectory,
                                 10)
        if offer_suction:
            self.create_service(SetBool, SUCTION_SERVICE, self._on_suction)
        self.create_timer(period_s, self._step)

    # --- what the tests read ----------------------------------------------------------
    @property
    def positions(self) -> np.ndarray:
        with self._lock:
            return self._positions.copy()

    def trajectories(self) -> List[JointTrajectory]:
        with self._lock:
            return [message for kind, message in self.events if kind == 'trajectory']

    def suction_calls(self) -> List[bool]:
        with self._lock:
            return [on for kind, on in self.events if kind == 'suction']

    def go_silent(self, silent: bool = True):
        with self._lock:
            self.silent = silent
            self._active = None

    # --- the robot --------------------------------------------------------------------
    def _on_trajectory(self, message: JointTrajectory):
        samples = samples_from_trajectory(message, self.joint_names)
        with self._lock:
            self.events.append(('trajectory', message))
            self.arrival_s.append(time.monotonic())
            if not self.silent:
                self._active = (samples, time.monotonic())

    def _on_suction(self, request: SetBool.Request, response: SetBool.Response):
        with self._lock:
            delay = self.suction_delays.pop(0) if self.suction_delays else 0.0
        time.sleep(delay)
        with self._lock:
            self.events.append(('suction', bool(request.data)))
            self.arrival_s.append(time.monotonic())
            refused = self.refuse_suction
            if not refused:
                self.suction_on = bool(request.data)
            grasped = self.suction_on and self.grasp_works
        self._grasp_publisher.publish(Bool(data=grasped))
        response.success = not refused
        response.message = 'refused by the fake robot' if refused else 'ok'
        return response

    def _step(self):
        with self._lock:
            if self.silent:
                return
            if self._active is not None:
                samples, start = self._active
                t = (time.monotonic() - start) * self.speed
                if t >= samples.times[-1]:
                    self._positions = samples.final_positions
                    self._active = None
                elif t >= samples.times[0]:
                    self._positions = np.array([
                        np.interp(t, samples.times, samples.positions[:, j])
                        for j in range(samples.num_joints)])
            positions = self._positions.copy()
            grasped = self.suction_on and self.grasp_works
        state = JointState()
        state.header.stamp = self.get_clock().now().to_msg()
        self.published[(state.header.stamp.sec, state.header.stamp.nanosec)] = positions
        state.name = [*self.joint_names, *FINGER_JOINTS]
        state.position = [*positions.tolist(), 0.0, 0.0]
        self._state_publisher.publish(state)
        self._ticks += 1
        if self._ticks % 5 == 0:  # the grasp sensor at a fifth of the rate (and on change)
            self._grasp_publisher.publish(Bool(data=grasped))
