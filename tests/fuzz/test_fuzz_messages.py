"""Fuzz the message decoders: sensor_msgs/Image (image_to_array, the colour / depth
conversions, HeightmapPairs) and the [pick, place] PoseArray (pick_place_messages.action_of,
the executor's command_from_poses). Property: the documented error, or a result that meets
the contract (shapes, dtypes, finite values)."""

import math

from geometry_msgs.msg import Pose, PoseArray
import numpy as np
from sensor_msgs.msg import Image

from tvf_executor.execution import command_from_poses, CommandRejected, ExecutorConfig
from tvf_perception.image_messages import (color_to_rgb, depth_to_metres, HeightmapPairs,
                                           image_to_array, ImageEncodingError)
from tvf_perception.observation import Observation
from tvf_perception.pick_place_messages import action_of, message_arrays
from tvf_perception.workspace import load_workspace

# The default arm's base frame (the conftest workspace's), with the other arm's and the
# pybullet model's base frame among the wrong ones.
FRAME = load_workspace().frame_id
ENCODINGS = {'rgb8': (np.uint8, 3), 'bgr8': (np.uint8, 3), 'mono8': (np.uint8, 1),
             '32FC1': (np.float32, 1), '16UC1': (np.uint16, 1)}
OTHER_ENCODINGS = ['', '64FC1', 'RGB8', 'rgba8', '32FC1 ', 'bayer_rggb8', '\x00']
NUMBERS = [float('nan'), float('inf'), -float('inf'), 1e308, -1e308, 1e-310, 0.0, -0.0, 1.0,
           -1.0, 0.5, 1e6]


def _image(rng, shape=None) -> Image:
    message = Image()
    encodings = list(ENCODINGS) + OTHER_ENCODINGS
    message.encoding = encodings[int(rng.integers(len(encodings)))]
    dtype, channels = ENCODINGS.get(message.encoding, (np.uint8, 1))
    if shape is None:
        shape = (int(rng.integers(0, 7)), int(rng.integers(0, 7)))
    message.height, message.width = shape
    if rng.random() < 0.05:
        message.width = int(rng.integers(2 ** 20, 2 ** 32))
    row = message.width * channels * np.dtype(dtype).itemsize
    message.step = max(0, row + int(rng.integers(-2, 4))) if rng.random() < 0.3 else row
    message.step = min(message.step, 2 ** 32 - 1)
    size = message.step * message.height
    if rng.random() < 0.2 or size > 10 ** 6:
        size = int(rng.integers(0, 64))
    message.data = rng.bytes(size)
    message.is_bigendian = int(rng.choice([0, 0, 0, 1, 2, 255]))
    message.header.stamp.sec = int(rng.integers(0, 2 ** 31))
    return message


def test_image_decoders_fuzz(run_cases):
    outcomes = {'refused': 0, 'decoded': 0}

    def case(rng, index):
        message = _image(rng)
        try:
            array, encoding = image_to_array(message)
        except ImageEncodingError as error:
            assert '\n' not in str(error)
            outcomes['refused'] += 1
            return
        outcomes['decoded'] += 1
        dtype, channels = ENCODINGS[encoding]
        expected = (message.height, message.width) + ((channels,) if channels > 1 else ())
        assert array.shape == expected and array.dtype == dtype
        assert not message.is_bigendian or array.dtype.itemsize == 1
        for convert in (color_to_rgb, depth_to_metres):
            try:
                converted = convert(array, encoding)
            except ImageEncodingError:
                continue
            assert converted.shape[:2] == array.shape[:2]
            assert converted.dtype in (np.uint8, np.float32)

    seconds = run_cases(41, case)
    assert outcomes['refused'] > 100 and outcomes['decoded'] > 50, outcomes
    print(f'image_to_array fuzz: {outcomes} in {seconds:.1f} s')


def test_heightmap_pairs_fuzz(run_cases):
    now_ns = 1_000 * 10 ** 9
    outcomes = {'refused': 0, 'waiting': 0, 'paired': 0}

    def case(rng, index):
        pairs = HeightmapPairs((4, 5), depth=2, now_ns=lambda: now_ns, max_height_m=0.28)
        first = int(rng.integers(2))
        for step in range(4):
            kind = ('color', 'height')[(first + step) % 2]
            if rng.random() < 0.3:
                message = _image(rng, (4, 5))
            else:
                message = _image(rng, (4, 5))
                if kind == 'color':
                    array = rng.integers(0, 256, (4, 5, 3), dtype=np.uint8)
                    message.encoding, message.step = 'rgb8', 15
                else:
                    array = rng.uniform(0.0, 0.25, (4, 5)).astype(np.float32)
                    if rng.random() < 0.1:
                        array -= np.float32(rng.uniform(0.0, 1.0))
                    if rng.random() < 0.2:
                        with np.errstate(over='ignore'):  # 1e308 becomes inf in float32
                            array[int(rng.integers(4)), int(rng.integers(5))] = \
                                NUMBERS[int(rng.integers(len(NUMBERS)))]
                    message.encoding, message.step = '32FC1', 20
                message.data = array.tobytes()
                message.is_bigendian = 0
            stamp_ns = now_ns + int(rng.choice([-5, 0, 0, 0, 0, 0, 0, 2, 3600])) * 10 ** 9
            message.header.stamp.sec, message.header.stamp.nanosec = divmod(stamp_ns, 10 ** 9)
            try:
                result = pairs.add(kind, message)
            except ImageEncodingError as error:
                assert '\n' not in str(error)
                outcomes['refused'] += 1
                continue
            if result is None:
                outcomes['waiting'] += 1
                continue
            outcomes['paired'] += 1
            stamp, observation = result
            assert isinstance(observation, Observation) and stamp <= now_ns + 10 ** 9
            heights = observation.height_m
            assert np.isfinite(heights).all() and heights.min() >= -1e-4
            assert heights.max() <= 0.28 + 1e-4
            assert pairs.latest_color_stamp_ns <= now_ns + 10 ** 9

    seconds = run_cases(43, case)
    assert all(count > 20 for count in outcomes.values()), outcomes
    print(f'HeightmapPairs fuzz: {outcomes} in {seconds:.1f} s')


def _pose_array(rng) -> PoseArray:
    message = PoseArray()
    message.header.frame_id = ['', FRAME, FRAME, 'world', f'{FRAME} ', 'fer_link0',
                               'panda_link0', 'x' * 300][int(rng.integers(8))]
    for _ in range(int(rng.choice([0, 1, 2, 2, 2, 2, 3]))):
        pose = Pose()
        values = rng.uniform(-1.0, 1.0, 7)
        values[:3] = (rng.uniform(0.25, 0.75), rng.uniform(-0.25, 0.25), rng.uniform(0, 0.3))
        values[3:] = (0.0, 0.0, math.sin(values[5]), math.cos(values[5]))
        for _ in range(int(rng.integers(0, 3))):
            values[int(rng.integers(7))] = NUMBERS[int(rng.integers(len(NUMBERS)))]
        (pose.position.x, pose.position.y, pose.position.z, pose.orientation.x,
         pose.orientation.y, pose.orientation.z, pose.orientation.w) = (float(v) for v in values)
        message.poses.append(pose)
    return message


def test_pick_place_decoders_fuzz(workspace, run_cases):
    max_tilt = ExecutorConfig().max_tilt_rad
    outcomes = {'refused': 0, 'decoded': 0}

    def case(rng, index):
        message = _pose_array(rng)
        try:
            action, pick_z, place_z = action_of(message)
        except ValueError as error:
            assert '\n' not in str(error)
        else:
            assert np.isfinite([action.pick.x, action.pick.y, action.pick.yaw, action.place.x,
                                action.place.y, action.place.yaw, pick_z, place_z]).all()
        positions, quats = message_arrays(message)
        try:
            command = command_from_poses(positions, quats, message.header.frame_id, workspace,
                                         max_tilt)
        except CommandRejected as error:
            assert '\n' not in str(error)
            outcomes['refused'] += 1
            return
        outcomes['decoded'] += 1
        action = command.action
        assert np.isfinite([action.pick.x, action.pick.y, action.pick.yaw, action.place.x,
                            action.place.y, action.place.yaw, command.pick_height_m,
                            command.place_height_m]).all()

    seconds = run_cases(47, case)
    assert outcomes['refused'] > 100 and outcomes['decoded'] > 50, outcomes
    print(f'PoseArray decoders fuzz: {outcomes} in {seconds:.1f} s')
