"""Temporal filter of one camera's depth and colour: the mean over recent frames of a static
scene, restarted per pixel when the scene moves.

A stereo camera's depth noise is independent from frame to frame, so the mean of N frames of
a scene at rest has 1/sqrt(N) of it (a D435's 3.8 mm at 1 m becomes 1.3 mm over 8 frames,
less than a D415's single frame). Each pixel keeps the running mean of its valid depths
since its last restart, over at most `frames` frames (then an exponential mean with weight
1 / frames): a new depth further than `reset_m` from the mean restarts the pixel (something
moved there), a pixel without valid depth keeps its mean for up to `frames` frames (a
dropout) and then reads no data. Colour is averaged alongside. This is the RealSense SDK's
temporal filter in spirit, written here so the node and the simulator share it.
"""

from dataclasses import dataclass
import math
import numbers
from pathlib import Path
from typing import Optional, Tuple, Union

import numpy as np

from tvf_perception.config_files import load_config_section


@dataclass(frozen=True)
class TemporalFilterConfig:
    """frames: frames averaged (1 = off). reset_m: a pixel whose new depth differs from its
    mean by more than this restarts."""

    frames: int = 8
    reset_m: float = 0.025

    def __post_init__(self):
        if isinstance(self.frames, bool) or not isinstance(self.frames, numbers.Integral) \
                or not 1 <= self.frames <= 1000:
            raise ValueError(f'TemporalFilterConfig.frames must be an integer in 1..1000, got '
                             f'{self.frames!r}')
        if isinstance(self.reset_m, bool) or not isinstance(self.reset_m, numbers.Real) \
                or not math.isfinite(self.reset_m) or self.reset_m <= 0:
            raise ValueError(f'TemporalFilterConfig.reset_m must be a number > 0, got '
                             f'{self.reset_m!r}')


class TemporalDepthFilter:
    """The filter of one camera; `update` takes each new frame and returns the filtered one."""

    def __init__(self, config: TemporalFilterConfig = TemporalFilterConfig()):
        if not isinstance(config, TemporalFilterConfig):
            raise ValueError(f'TemporalDepthFilter needs a TemporalFilterConfig, got '
                             f'{type(config).__name__}')
        self.config = config
        self._depth = None
        self._color = None
        self._count = None
        self._missed = None

    def reset(self) -> None:
        self._depth = None

    def update(self, color: np.ndarray, depth_m: np.ndarray,
               depth_range_m: Tuple[float, float]) -> Tuple[np.ndarray, np.ndarray]:
        """Add one frame ((h, w, 3) uint8, (h, w) float32 metres); returns the filtered colour
        (uint8) and depth (float32, NaN = no data). Inputs are not modified."""
        near, far = depth_range_m
        with np.errstate(invalid='ignore'):
            valid = np.isfinite(depth_m) & (depth_m > near) & (depth_m < far)
        if self._depth is None or self._depth.shape != depth_m.shape:
            self._depth = np.where(valid, depth_m, np.nan).astype(np.float32)
            self._color = color.astype(np.float32)
            self._count = valid.astype(np.int32)
            self._missed = np.zeros(depth_m.shape, dtype=np.int32)
        else:
            with np.errstate(invalid='ignore'):
                restart = valid & ((self._count == 0)
                                   | ~(np.abs(depth_m - self._depth) <= self.config.reset_m))
            follow = valid & ~restart
            self._count[restart] = 1
            self._count[follow] = np.minimum(self._count[follow] + 1, self.config.frames)
            weight = np.zeros(depth_m.shape, dtype=np.float32)
            weight[valid] = 1.0 / self._count[valid]
            self._depth[restart] = depth_m[restart]
            self._depth[follow] += weight[follow] * (depth_m[follow] - self._depth[follow])
            self._color[valid] += weight[valid][:, None] * (color[valid] - self._color[valid])
            self._missed[valid] = 0
            self._missed[~valid] += 1
            stale = self._missed >= self.config.frames
            self._count[stale] = 0
            self._depth[stale] = np.nan
        out_color = np.clip(np.rint(self._color), 0, 255).astype(np.uint8)
        return out_color, self._depth.copy()


def load_temporal_filter(path: Optional[Union[str, Path]] = None) -> TemporalFilterConfig:
    """The temporal_filter section of a perception config (default: tvf_perception's
    config/perception.yaml); frames 1 when the section is absent."""
    path, section = load_config_section(
        path, 'tvf_perception', 'perception.yaml', 'temporal_filter', 'perception config')
    if section is None:
        return TemporalFilterConfig(frames=1)
    if not isinstance(section, dict) or set(section) - {'frames', 'reset_m'}:
        raise ValueError(f'{path}: temporal_filter takes frames and reset_m, got {section!r}')
    try:
        return TemporalFilterConfig(**section)
    except ValueError as error:
        raise ValueError(f'{path}: {error}') from error
