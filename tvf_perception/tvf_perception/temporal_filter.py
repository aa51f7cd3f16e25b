"""Temporal filter of one camera's depth and colour over the frames of a scene at rest.

A stereo camera's depth noise is independent from frame to frame, so combining N frames of
a static scene cuts it by about sqrt(N) (a D435's 3.8 mm at 1 m becomes about 1.6 mm over 8
frames with the median, less than a D415's single frame). Each pixel's depth is the median
of its valid depths over the last `frames` frames: unlike a mean, a median ignores the
flying pixels and dropouts that come and go at depth edges (a mean averages a flying pixel
into the table beside a block and lifts it into a ghost). A pixel needs valid depth in at
least `min_valid_fraction` of the frames, else it reads no data. Colour is the mean over the
frames (exposure flicker and colour noise average out).

The window slides: a pixel whose scene changed follows within half the window. `moved`
tells whether a new frame shows a scene that moved against the first frame since the last
reset (more than
`motion_fraction` of the pixels valid in both differ by more than `motion_m` times the
square of the depth in metres, as stereo noise grows: the arm in the view, a block put
down); the owner then resets the filter, so that the next result holds
only frames of the new scene (tvf_perception.perception_node).
"""

from dataclasses import dataclass
import math
from pathlib import Path
from typing import Optional, Tuple, Union

import numpy as np

from tvf_perception.config_files import load_config_section
from tvf_perception.validation import require_number, require_positive_int


@dataclass(frozen=True)
class TemporalFilterConfig:
    """frames: frames combined (1 = off). min_valid_fraction: a pixel needs valid depth in at
    least this fraction of the frames it holds (at least one frame). motion_m,
    motion_fraction: a frame in which more than motion_fraction of the pixels differ from
    the first frame since the last reset by more than motion_m at 1 m (scaled with the
    square of the depth) shows a scene that moved."""

    frames: int = 8
    min_valid_fraction: float = 0.25
    motion_m: float = 0.025
    motion_fraction: float = 0.02

    def __post_init__(self):
        require_positive_int('TemporalFilterConfig.frames', self.frames, maximum=64)
        require_number('TemporalFilterConfig.min_valid_fraction', self.min_valid_fraction,
                       low=0.0, high=1.0)
        for name in ('motion_m', 'motion_fraction'):
            require_number(f'TemporalFilterConfig.{name}', getattr(self, name), low=0.0,
                           high=1.0, low_open=True)


class TemporalDepthFilter:
    """The filter of one camera: `add` each new frame, `result` for the filtered frame (or
    `update` for both); `reset` when the scene moved."""

    def __init__(self, config: TemporalFilterConfig = TemporalFilterConfig()):
        if not isinstance(config, TemporalFilterConfig):
            raise ValueError(f'TemporalDepthFilter needs a TemporalFilterConfig, got '
                             f'{type(config).__name__}')
        self.config = config
        # Pixel-major, so that a pixel's frames lie side by side for the sort of `result`.
        self._depth: Optional[np.ndarray] = None  # (h * w, frames) float32, NaN = no data
        self._color: Optional[np.ndarray] = None  # (frames, h * w, 3) uint8
        self._shape: Optional[Tuple[int, int]] = None
        self._first: Optional[np.ndarray] = None  # (h * w,) the first frame since the reset
        self._held = 0
        self._next = 0

    def reset(self) -> None:
        """Forget every frame: the next one starts afresh."""
        self._held = 0
        self._next = 0

    @property
    def frames_held(self) -> int:
        """Frames the result is made of (0 right after a reset)."""
        return self._held

    def moved(self, depth_m: np.ndarray, depth_range_m: Tuple[float, float]) -> bool:
        """Whether this depth frame shows a scene that moved against the first frame since
        the last reset (see TemporalFilterConfig); False with no frame held or another image
        size."""
        if self._held == 0 or self._shape != depth_m.shape:
            return False
        near, far = depth_range_m
        first = self._first
        depth_m = depth_m.reshape(-1)
        with np.errstate(invalid='ignore'):
            both = np.isfinite(first) & (depth_m > near) & (depth_m < far)
            # Stereo noise grows with the square of the depth, and so does the threshold.
            threshold = np.float32(self.config.motion_m) * np.square(first)
            changed = np.count_nonzero(both & (np.abs(depth_m - first) > threshold))
        compared = np.count_nonzero(both)
        return compared > 0 and changed > self.config.motion_fraction * compared

    def add(self, color: np.ndarray, depth_m: np.ndarray,
            depth_range_m: Tuple[float, float]) -> None:
        """Add one frame: (h, w, 3) uint8 colour and (h, w) float32 depth in metres (NaN, 0
        or outside the open depth range = no data). Inputs are not modified; a frame of
        another size restarts the filter."""
        if not isinstance(color, np.ndarray) or not isinstance(depth_m, np.ndarray) \
                or depth_m.ndim != 2 or color.shape != depth_m.shape + (3,):
            raise ValueError(f'TemporalDepthFilter.add needs (h, w, 3) colour and (h, w) depth, '
                             f'got {getattr(color, "shape", color)!r} and '
                             f'{getattr(depth_m, "shape", depth_m)!r}')
        near, far = depth_range_m
        if self._shape != depth_m.shape:
            pixels = depth_m.size
            self._depth = np.empty((pixels, self.config.frames), dtype=np.float32)
            self._color = np.empty((self.config.frames, pixels, 3), dtype=np.uint8)
            self._shape = depth_m.shape
            self.reset()
        with np.errstate(invalid='ignore'):
            valid = np.isfinite(depth_m) & (depth_m > near) & (depth_m < far)
        frame = np.where(valid, depth_m, np.float32(np.nan)).reshape(-1)
        self._depth[:, self._next] = frame
        if self._held == 0:
            self._first = frame
        self._color[self._next] = color.reshape(-1, 3)
        self._next = (self._next + 1) % self.config.frames
        self._held = min(self._held + 1, self.config.frames)

    def result(self) -> Tuple[np.ndarray, np.ndarray]:
        """The filtered colour ((h, w, 3) uint8) and depth ((h, w) float32, NaN = no data) of
        the frames held."""
        if self._held == 0:
            raise ValueError('TemporalDepthFilter.result: no frame added since the last reset')
        held = self._held
        latest = (self._next - 1) % self.config.frames
        shape = self._shape
        if held == 1:
            return (self._color[latest].reshape(shape + (3,)).copy(),
                    self._depth[:, latest].reshape(shape).copy())
        # The frames held are the first `held` columns (the window fills from column 0).
        depth = self._depth[:, :held]
        count = held - np.count_nonzero(np.isnan(depth), axis=1)
        # Only pixels with data in enough frames are worked on (a windowed render, the part
        # of an image that sees the workspace): the rest read no data.
        pixels = np.flatnonzero(count >= max(1, math.ceil(self.config.min_valid_fraction
                                                          * held)))
        out_depth = np.full(depth.shape[0], np.nan, dtype=np.float32)
        ordered = np.sort(depth[pixels], axis=1)  # (pixels, held), NaN sorts last
        k = count[pixels]
        rows = np.arange(len(pixels))
        out_depth[pixels] = 0.5 * (ordered[rows, (k - 1) // 2] + ordered[rows, k // 2])
        total = self._color[0].astype(np.uint16)
        for frame in range(1, held):
            total += self._color[frame]
        out_color = ((total + held // 2) // held).astype(np.uint8)
        return out_color.reshape(shape + (3,)), out_depth.reshape(shape)

    def update(self, color: np.ndarray, depth_m: np.ndarray,
               depth_range_m: Tuple[float, float]) -> Tuple[np.ndarray, np.ndarray]:
        """`add` this frame and return `result()`."""
        self.add(color, depth_m, depth_range_m)
        return self.result()


def load_temporal_filter(path: Optional[Union[str, Path]] = None) -> TemporalFilterConfig:
    """The temporal_filter section of a perception config (default: tvf_perception's
    config/perception.yaml); frames 1 when the section is absent."""
    path, section = load_config_section(
        path, 'tvf_perception', 'perception.yaml', 'temporal_filter', 'perception config')
    if section is None:
        return TemporalFilterConfig(frames=1)
    fields = {'frames', 'min_valid_fraction', 'motion_m', 'motion_fraction'}
    if not isinstance(section, dict) or set(section) - fields:
        raise ValueError(f'{path}: temporal_filter takes {sorted(fields)}, got {section!r}')
    try:
        return TemporalFilterConfig(**section)
    except ValueError as error:
        raise ValueError(f'{path}: {error}') from error
