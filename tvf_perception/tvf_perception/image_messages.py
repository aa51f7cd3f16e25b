"""sensor_msgs/Image <-> numpy (cv_bridge is not on PyPI). No rclpy: message types only."""

from typing import Callable, Dict, Optional, Tuple

import numpy as np
from sensor_msgs.msg import Image

from tvf_perception.observation import Observation
from tvf_perception.ros_interfaces import NS_PER_S, stamp_to_ns

_ENCODINGS = {
    # encoding: (dtype, channels)
    'rgb8': (np.uint8, 3),
    'bgr8': (np.uint8, 3),
    'mono8': (np.uint8, 1),
    '32FC1': (np.float32, 1),
    '16UC1': (np.uint16, 1),
}

# A map stamped further than this ahead of the receiver's clock is refused (clock skew
# between synchronised machines stays far below).
MAX_FUTURE_STAMP_S = 1.0
# Heights may lie below 0 (the table) or above the workspace height by float rounding only.
HEIGHT_SLACK_M = 1e-4


class ImageEncodingError(ValueError):
    """An Image message whose encoding, size or data does not add up, or (HeightmapPairs) a
    heightmap whose stamp or heights cannot be right."""


def image_to_array(message: Image) -> Tuple[np.ndarray, str]:
    """Array of an Image message (a copy, row padding removed) and its encoding."""
    if message.encoding not in _ENCODINGS:
        raise ImageEncodingError(f'unsupported encoding {message.encoding!r}; '
                                 f'expected one of {sorted(_ENCODINGS)}')
    dtype, channels = _ENCODINGS[message.encoding]
    item = np.dtype(dtype).itemsize
    if message.is_bigendian and item > 1:
        # Every publisher of this graph (RealSense driver, sim bridge, perception) writes
        # little-endian data; a set flag is a mislabelled image, whose bytes read the other
        # way round would give phantom depths.
        raise ImageEncodingError(f'{message.encoding} image flagged is_bigendian='
                                 f'{message.is_bigendian}: only little-endian data is accepted')
    row_bytes = message.width * channels * item
    if message.width == 0 or message.height == 0 or message.step < row_bytes:
        raise ImageEncodingError(f'bad image geometry {message.width} x {message.height}, '
                                 f'step {message.step} for {message.encoding}')
    data = np.frombuffer(bytes(message.data), dtype=np.uint8)
    if data.size != message.step * message.height:
        raise ImageEncodingError(f'image data has {data.size} bytes, expected '
                                 f'{message.step * message.height}')
    rows = data.reshape(message.height, message.step)[:, :row_bytes]
    array = rows.copy().view(np.dtype(dtype).newbyteorder('<'))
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
    raises ImageEncodingError and changes nothing. Refused too: heights that are negative or
    non-finite or (with `max_height_m`) above the workspace, and, with `now_ns` (the
    receiver's clock), stamps more than `max_future_s` ahead of it, which would otherwise
    outrank every correctly stamped map after them. Each kind keeps at most `depth` images
    waiting for their partner. `latest_color_stamp_ns` is the newest colour map accepted
    (what a pixel click on the displayed map refers to).
    """

    ENCODINGS = {'color': 'rgb8', 'height': '32FC1'}

    def __init__(self, grid_shape: Tuple[int, int], depth: int = 4,
                 now_ns: Optional[Callable[[], int]] = None,
                 max_height_m: Optional[float] = None,
                 max_future_s: float = MAX_FUTURE_STAMP_S):
        self._grid_shape = tuple(grid_shape)
        self._depth = depth
        self._now_ns = now_ns
        self._max_height_m = max_height_m
        self._max_future_ns = int(max_future_s * NS_PER_S)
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
        if self._now_ns is not None:
            ahead_ns = stamp - int(self._now_ns())
            if ahead_ns > self._max_future_ns:
                raise ImageEncodingError(
                    f'heightmap {kind} stamped {ahead_ns / NS_PER_S:.2f} s in the future (at '
                    f'most {self._max_future_ns / NS_PER_S:g} s): is the sender clock wrong?')
        if kind == 'height':
            self._check_heights(array)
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

    def _check_heights(self, height_m: np.ndarray) -> None:
        finite = np.isfinite(height_m)
        if not finite.all():
            raise ImageEncodingError(f'heightmap height holds {int((~finite).sum())} '
                                     f'non-finite values')
        low, high = float(height_m.min()), float(height_m.max())
        if low < -HEIGHT_SLACK_M:
            raise ImageEncodingError(f'heightmap height holds negative heights (down to '
                                     f'{low:.3f} m): heights are metres above the table')
        if self._max_height_m is not None and high > self._max_height_m + HEIGHT_SLACK_M:
            raise ImageEncodingError(f'heightmap height reaches {high:.3f} m, above the '
                                     f'workspace height {self._max_height_m:.3f} m')
