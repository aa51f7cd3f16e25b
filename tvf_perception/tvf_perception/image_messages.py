"""sensor_msgs/Image <-> numpy (cv_bridge is not on PyPI). No rclpy: message types only."""

from typing import Dict, Optional, Tuple

import numpy as np
from sensor_msgs.msg import Image

from tvf_perception.observation import Observation
from tvf_perception.ros_interfaces import stamp_to_ns

_ENCODINGS = {
    # encoding: (dtype, channels)
    'rgb8': (np.uint8, 3),
    'bgr8': (np.uint8, 3),
    'mono8': (np.uint8, 1),
    '32FC1': (np.float32, 1),
    '16UC1': (np.uint16, 1),
}


class ImageEncodingError(ValueError):
    """An Image message whose encoding, size or data does not add up."""


def image_to_array(message: Image) -> Tuple[np.ndarray, str]:
    """Array of an Image message (a copy, row padding removed) and its encoding."""
    if message.encoding not in _ENCODINGS:
        raise ImageEncodingError(f'unsupported encoding {message.encoding!r}; '
                                 f'expected one of {sorted(_ENCODINGS)}')
    dtype, channels = _ENCODINGS[message.encoding]
    item = np.dtype(dtype).itemsize
    row_bytes = message.width * channels * item
    if message.width == 0 or message.height == 0 or message.step < row_bytes:
        raise ImageEncodingError(f'bad image geometry {message.width} x {message.height}, '
                                 f'step {message.step} for {message.encoding}')
    data = np.frombuffer(bytes(message.data), dtype=np.uint8)
    if data.size != message.step * message.height:
        raise ImageEncodingError(f'image data has {data.size} bytes, expected '
                                 f'{message.step * message.height}')
    rows = data.reshape(message.height, message.step)[:, :row_bytes]
    big_endian_data = bool(message.is_bigendian)
    array = rows.copy().view(np.dtype(dtype).newbyteorder('>' if big_endian_data else '<'))
    array = array.astype(dtype).reshape(message.height, message.width, channels)
    return (array[:, :, 0] if channels == 1 else array), message.encoding


def array_to_image(array: np.ndarray, encoding: str, stamp=None, frame_id: str = '') -> Image:
    """Image message of `array` with `encoding` (rgb8, bgr8, mono8, 32FC1 or 16UC1)."""
    if encoding not in _ENCODINGS:
        raise ImageEncodingError(f'unsupported encoding {encoding!r}')
    dtype, channels = _ENCODINGS[encoding]
    expected_ndim = 3 if channels > 1 else 2
    if array.ndim != expected_ndim or (channels > 1 and array.shape[2] != channels):
        raise ImageEncodingError(f'{encoding} needs shape (H, W{", 3" if channels > 1 else ""})'
                                 f', got {array.shape}')
    contiguous = np.ascontiguousarray(array, dtype=np.dtype(dtype).newbyteorder('<'))
    message = Image()
    if stamp is not None:
        message.header.stamp = stamp
    message.header.frame_id = frame_id
    message.height, message.width = int(array.shape[0]), int(array.shape[1])
    message.encoding = encoding
    message.is_bigendian = 0
    message.step = message.width * channels * contiguous.itemsize
    message.data = contiguous.tobytes()
    return message


def color_to_rgb(array: np.ndarray, encoding: str) -> np.ndarray:
    """An (H, W, 3) uint8 RGB image from an rgb8 or bgr8 array."""
    if encoding == 'rgb8':
        return array
    if encoding == 'bgr8':
        return np.ascontiguousarray(array[:, :, ::-1])
    raise ImageEncodingError(f'colour images must be rgb8 or bgr8, got {encoding!r}')


def depth_to_metres(array: np.ndarray, encoding: str) -> np.ndarray:
    """Depth in metres (float32) from 32FC1 metres or 16UC1 millimetres (0 = no data)."""
    if encoding == '32FC1':
        return array.astype(np.float32, copy=False)
    if encoding == '16UC1':
        return array.astype(np.float32) * np.float32(0.001)
    raise ImageEncodingError(f'depth images must be 32FC1 or 16UC1, got {encoding!r}')


class HeightmapPairs:
    """Pairs perception's colour (`rgb8`) and height (`32FC1`) map messages by stamp.

    `add(kind, message)` checks one image against the grid shape and returns
    (stamp_ns, Observation) once both images of a stamp have arrived, else None; a bad image
    raises ImageEncodingError and changes nothing. Each kind keeps at most `depth` images
    waiting for their partner. `latest_color_stamp_ns` is the newest colour map seen (what a
    pixel click on the displayed map refers to).
    """

    ENCODINGS = {'color': 'rgb8', 'height': '32FC1'}

    def __init__(self, grid_shape: Tuple[int, int], depth: int = 4):
        self._grid_shape = tuple(grid_shape)
        self._depth = depth
        self._pending: Dict[str, Dict[int, np.ndarray]] = {'color': {}, 'height': {}}
        self.latest_color_stamp_ns: Optional[int] = None

    def add(self, kind: str, message: Image) -> Optional[Tuple[int, Observation]]:
        array, encoding = image_to_array(message)
        expected = self.ENCODINGS[kind]
        if encoding != expected:
            raise ImageEncodingError(f'heightmap {kind} must be {expected}, got {encoding}')
        if array.shape[:2] != self._grid_shape:
            raise ImageEncodingError(f'heightmap {kind} is {array.shape[:2]}, the '
                                     f'workspace grid {self._grid_shape}')
        stamp = stamp_to_ns(message.header.stamp)
        if kind == 'color':
            self.latest_color_stamp_ns = max(stamp, self.latest_color_stamp_ns or 0)
        mine = self._pending[kind]
        other = self._pending['height' if kind == 'color' else 'color']
        if stamp not in other:
            mine[stamp] = array
            for old in sorted(mine)[:-self._depth]:
                del mine[old]
            return None
        partner = other.pop(stamp)
        color, height = (array, partner) if kind == 'color' else (partner, array)
        try:
            observation = Observation(np.ascontiguousarray(color), np.ascontiguousarray(height))
        except ValueError as error:
            raise ImageEncodingError(f'heightmap pair of stamp {stamp}: {error}') from error
        return stamp, observation
