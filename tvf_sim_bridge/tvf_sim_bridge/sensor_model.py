"""A model of a real RGB-D camera for the simulator: stereo depth noise, 16UC1 quantisation,
holes, edge dropouts and flying pixels, colour noise and exposure, and calibration error.

The simulator renders exact images from exact poses. A RealSense D4xx does not: its depth
noise grows with the square of the distance (RMS = z^2 * subpixel / (focal_px * baseline),
Intel's figure, ../shared/REFERENCE.md section 9), it publishes whole millimetres (16UC1,
0 = no data), it loses pixels at random and along depth edges, it returns points between
the two sides of an edge, its colour is noisy and its exposure drifts; and the pose the
calibration file gives a camera is never the pose it is mounted at. `SensorModel` adds all
of that to each rendered view; `SimWorld` renders each camera from `render_camera()` (the
calibration pose moved by the camera's `CalibrationError`) and hands perception the
calibration file's camera, as a real cell does.

Everything is off unless asked for (`SimWorld(sensor_model=None)` renders exact images) and
a model is reproducible: one `np.random.Generator` seeded from `SensorModelConfig.seed`
draws every random number, in the order the views are rendered, and `reseed(key)` restarts
it from the seed and a key (SimWorld keys each view by its scene and camera, so that two
runs that reach the same scene draw the same faults). Profiles live in
config/sensor_model.yaml (`load_sensor_model_config(profile)`).
"""

import argparse
from dataclasses import dataclass, field, replace
import math
import numbers
from pathlib import Path
from typing import Dict, Optional, Sequence, Tuple, Union

import numpy as np

from tvf_perception.camera import CameraModel
from tvf_perception.config_files import load_config_section
from tvf_perception.validation import require_bool, require_number, require_positive_int

_MM_PER_M = 1000.0
_UINT16_MAX = 65535


def stereo_noise_coefficient(baseline_m: float, focal_px: float, subpixel: float) -> float:
    """c in sigma_z = c * z^2 (1/m) of a stereo camera: subpixel / (focal_px * baseline_m)."""
    return float(subpixel) / (float(focal_px) * float(baseline_m))


def rotation_from_vector(rotvec) -> np.ndarray:
    """Rotation matrix of a rotation vector (axis * angle in rad), Rodrigues' formula."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-15:
        return np.eye(3)
    x, y, z = rotvec / angle
    skew = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle) * skew + (1.0 - math.cos(angle)) * skew @ skew


def _vector3(owner: str, name: str, value) -> Tuple[float, float, float]:
    array = np.asarray(value, dtype=np.float64) if not isinstance(value, str) else None
    if array is None or array.shape != (3,) or not np.all(np.isfinite(array)):
        raise ValueError(f'{owner}.{name} must be 3 finite numbers, got {value!r}')
    return tuple(float(v) for v in array)


@dataclass(frozen=True)
class CalibrationError:
    """How far one camera is mounted from its calibration, in its optical frame.

    The camera renders from `calibration_pose @ T(translation_m, rotation_vector)`: a
    translation (m) and a rotation about the optical centre (rotation vector, degrees),
    both in the calibration's optical frame (z forward, x right, y down).
    """

    camera: str
    translation_m: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation_deg: Tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self):
        if not isinstance(self.camera, str) or not self.camera:
            raise ValueError(f'CalibrationError.camera must be a camera name, got '
                             f'{self.camera!r}')
        object.__setattr__(self, 'translation_m',
                           _vector3('CalibrationError', 'translation_m', self.translation_m))
        object.__setattr__(self, 'rotation_deg',
                           _vector3('CalibrationError', 'rotation_deg', self.rotation_deg))

    @property
    def transform(self) -> np.ndarray:
        """4 x 4 pose of the true optical frame in the calibrated optical frame."""
        error = np.eye(4)
        error[:3, :3] = rotation_from_vector(np.radians(self.rotation_deg))
        error[:3, 3] = self.translation_m
        return error

    @classmethod
    def random_direction(cls, camera: str, translation_m: float, rotation_deg: float,
                         rng: np.random.Generator) -> 'CalibrationError':
        """An error of the given sizes along a random direction and about a random axis."""
        directions = rng.standard_normal((2, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        return cls(camera, tuple(translation_m * directions[0]),
                   tuple(rotation_deg * directions[1]))


@dataclass(frozen=True)
class SensorModelConfig:
    """Every effect of the sensor model; each one is off at its zero value.

    Depth noise: zero-mean Gaussian along the optical axis with sigma = depth_noise_scale *
    z^2 * depth_subpixel / (depth_focal_px * depth_baseline_m) (Intel's RMS formula).
    quantize_mm: depth goes through 16UC1 whole millimetres (0 = no data) as a driver
    publishes it. Holes: a fraction `hole_fraction` of the image in square blobs of
    `hole_size_px` pixels reads no data. Depth edges (neighbouring pixels more than
    `edge_jump_m` apart): each edge pixel reads no data with probability `edge_dropout`,
    else with probability `flying_pixel` a depth between the two sides. `left_band_px`
    columns along the left image edge read no data (the stereo shadow of a D4xx).
    Colour: a per-frame exposure gain exp(N(0, exposure_sigma)) times `exposure_gain`, then
    Gaussian noise of `color_noise_sigma` (0..255 units), clipped to uint8.
    `calibration_errors`: per-camera mounting errors (CalibrationError).
    """

    seed: int = 0
    depth_baseline_m: float = 0.05
    depth_focal_px: float = 424.0
    depth_subpixel: float = 0.0
    depth_noise_scale: float = 1.0
    quantize_mm: bool = False
    hole_fraction: float = 0.0
    hole_size_px: int = 4
    edge_jump_m: float = 0.01
    edge_dropout: float = 0.0
    flying_pixel: float = 0.0
    left_band_px: int = 0
    exposure_gain: float = 1.0
    exposure_sigma: float = 0.0
    color_noise_sigma: float = 0.0
    calibration_errors: Tuple[CalibrationError, ...] = field(default_factory=tuple)

    def __post_init__(self):
        owner = 'SensorModelConfig'
        require_positive_int(f'{owner}.seed', self.seed, minimum=0)
        for name, low, high in (('depth_baseline_m', 1e-4, 10.0), ('depth_focal_px', 1.0, 1e5),
                                ('depth_subpixel', 0.0, 10.0),
                                ('depth_noise_scale', 0.0, 100.0),
                                ('hole_fraction', 0.0, 1.0), ('edge_jump_m', 1e-4, 10.0),
                                ('edge_dropout', 0.0, 1.0), ('flying_pixel', 0.0, 1.0),
                                ('exposure_gain', 0.0, 10.0), ('exposure_sigma', 0.0, 2.0),
                                ('color_noise_sigma', 0.0, 255.0)):
            object.__setattr__(self, name, require_number(f'{owner}.{name}',
                                                          getattr(self, name), low, high))
        for name, low in (('hole_size_px', 1), ('left_band_px', 0)):
            require_positive_int(f'{owner}.{name}', getattr(self, name), minimum=low)
        require_bool(f'{owner}.quantize_mm', self.quantize_mm)
        errors = tuple(self.calibration_errors)
        if not all(isinstance(error, CalibrationError) for error in errors):
            raise ValueError(f'{owner}.calibration_errors must hold CalibrationError entries')
        names = [error.camera for error in errors]
        if len(set(names)) != len(names):
            raise ValueError(f'{owner}.calibration_errors names a camera twice: {names}')
        object.__setattr__(self, 'calibration_errors', errors)

    @property
    def depth_noise_coefficient(self) -> float:
        """c (1/m) in sigma_z = c * z^2."""
        return self.depth_noise_scale * stereo_noise_coefficient(
            self.depth_baseline_m, self.depth_focal_px, self.depth_subpixel)

    def depth_sigma_m(self, depth_m):
        """The depth noise's standard deviation (m) at depth `depth_m` (m)."""
        return self.depth_noise_coefficient * np.square(depth_m)


class SensorModel:
    """Applies a SensorModelConfig to rendered views; see the module docstring."""

    def __init__(self, config: SensorModelConfig):
        if not isinstance(config, SensorModelConfig):
            raise ValueError(f'SensorModel needs a SensorModelConfig, got '
                             f'{type(config).__name__}')
        self.config = config
        self._rng = np.random.default_rng(config.seed)
        self._errors: Dict[str, CalibrationError] = {
            error.camera: error for error in config.calibration_errors}

    def reseed(self, key: Sequence[int]) -> None:
        """Draw every fault from here on from the stream of (config.seed, *key); `key` is
        non-negative integers. The same seed and key give the same faults."""
        for value in key:
            require_positive_int(f'SensorModel.reseed key {tuple(key)!r}: each', value,
                                 minimum=0)
        self._rng = np.random.default_rng([self.config.seed, *(int(v) for v in key)])

    def check_cameras(self, names) -> None:
        """Raise ValueError if a calibration error names a camera that is not in `names`."""
        unknown = sorted(set(self._errors) - set(names))
        if unknown:
            raise ValueError(f'sensor model: calibration_errors name unknown cameras {unknown}; '
                             f'cameras: {sorted(names)}')

    def render_camera(self, camera: CameraModel) -> CameraModel:
        """The camera as mounted: its calibration pose moved by its CalibrationError."""
        error = self._errors.get(camera.name)
        if error is None:
            return camera
        return replace(camera, optical_in_parent=camera.optical_in_parent @ error.transform)

    def apply(self, color: np.ndarray, depth_m: np.ndarray,
              depth_range_m: Tuple[float, float]) -> Tuple[np.ndarray, np.ndarray]:
        """One view as the sensor would deliver it: (h, w, 3) uint8 colour and (h, w) float32
        depth in metres, NaN where there is no data. Inputs are not modified."""
        near, far = depth_range_m
        depth = np.array(depth_m, dtype=np.float32)
        with np.errstate(invalid='ignore'):
            valid = np.isfinite(depth) & (depth > near) & (depth < far)
        depth[~valid] = np.nan
        # Only the rectangle that holds depth is worked on (a workspace-window render).
        rows, cols = np.flatnonzero(valid.any(axis=1)), np.flatnonzero(valid.any(axis=0))
        out_color = np.array(color, dtype=np.uint8)
        if len(rows):
            window = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
            out_color[window], depth[window] = self._apply(color[window], depth[window])
        if self.config.left_band_px:
            depth[:, :self.config.left_band_px] = np.nan
        return out_color, depth

    def _apply(self, color: np.ndarray, depth: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        config, rng = self.config, self._rng
        if config.edge_dropout > 0 or config.flying_pixel > 0:
            depth = self._edges(depth)
        if config.depth_noise_coefficient > 0:
            noise = rng.standard_normal(depth.shape, dtype=np.float32)
            depth += noise * np.float32(config.depth_noise_coefficient) * np.square(depth)
        if config.hole_fraction > 0:
            size = config.hole_size_px
            rows, cols = -(-depth.shape[0] // size), -(-depth.shape[1] // size)
            holes = rng.random((rows, cols)) < config.hole_fraction
            holes = np.repeat(np.repeat(holes, size, axis=0), size, axis=1)
            depth[holes[:depth.shape[0], :depth.shape[1]]] = np.nan
        if config.quantize_mm:
            with np.errstate(invalid='ignore'):
                millimetres = np.round(depth.astype(np.float64) * _MM_PER_M)
                keep = np.isfinite(millimetres) & (millimetres > 0) \
                    & (millimetres <= _UINT16_MAX)
            # What a 16UC1 driver publishes, read back as perception reads it.
            depth = np.where(keep, millimetres, 0).astype(np.uint16).astype(np.float32) \
                * np.float32(1.0 / _MM_PER_M)
            depth[~keep] = np.nan
        return self._color(color), depth

    def _edges(self, depth: np.ndarray) -> np.ndarray:
        """Drop or smear the pixels on either side of a depth jump."""
        config, rng = self.config, self._rng
        jump = np.float32(config.edge_jump_m)
        filled = np.nan_to_num(depth, nan=np.float32(np.inf))
        edge = np.zeros(depth.shape, dtype=bool)
        partner = np.full(depth.shape, np.nan, dtype=np.float32)
        with np.errstate(invalid='ignore'):
            for axis in (0, 1):
                difference = np.abs(np.diff(filled, axis=axis))
                step = (difference > jump) & np.isfinite(difference)
                low = [slice(None)] * 2
                high = [slice(None)] * 2
                low[axis], high[axis] = slice(0, -1), slice(1, None)
                edge[tuple(low)] |= step
                edge[tuple(high)] |= step
                partner[tuple(low)] = np.where(step, depth[tuple(high)], partner[tuple(low)])
                partner[tuple(high)] = np.where(step, depth[tuple(low)], partner[tuple(high)])
        draw = rng.random(depth.shape)
        out = depth.copy()
        out[edge & (draw < config.edge_dropout)] = np.nan
        flying = edge & (draw >= config.edge_dropout) \
            & (draw < config.edge_dropout + (1.0 - config.edge_dropout) * config.flying_pixel)
        # One draw per pixel whatever the content, so that a scene that moved by a hair
        # draws the same numbers for every other pixel (SimWorld's common random numbers).
        mix = rng.random(depth.shape, dtype=np.float32)[flying]
        out[flying] = depth[flying] + mix * (partner[flying] - depth[flying])
        return out

    def _color(self, color: np.ndarray) -> np.ndarray:
        config, rng = self.config, self._rng
        gain = config.exposure_gain
        if config.exposure_sigma > 0:
            gain *= math.exp(config.exposure_sigma * float(rng.standard_normal()))
        if gain == 1.0 and config.color_noise_sigma == 0:
            return np.array(color, dtype=np.uint8)
        out = color.astype(np.float32) * np.float32(gain)
        if config.color_noise_sigma > 0:
            out += rng.standard_normal(out.shape, dtype=np.float32) \
                * np.float32(config.color_noise_sigma)
        return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def _calibration_errors(entries, seed: int, source: str) -> Tuple[CalibrationError, ...]:
    """CalibrationErrors of a profile; a scalar size means a random direction (seeded)."""
    if entries is None:
        return ()
    if not isinstance(entries, list):
        raise ValueError(f'{source}: calibration_errors must be a list, got {entries!r}')
    rng = np.random.default_rng([seed, 7919])
    errors = []
    for entry in entries:
        if not isinstance(entry, dict) or 'camera' not in entry \
                or set(entry) - {'camera', 'translation_m', 'rotation_deg'}:
            raise ValueError(f'{source}: a calibration error needs camera and optionally '
                             f'translation_m and rotation_deg, got {entry!r}')
        translation = entry.get('translation_m', 0.0)
        rotation = entry.get('rotation_deg', 0.0)
        if isinstance(translation, numbers.Real) and isinstance(rotation, numbers.Real):
            errors.append(CalibrationError.random_direction(
                str(entry['camera']), float(translation), float(rotation), rng))
        else:
            errors.append(CalibrationError(str(entry['camera']), translation, rotation))
    return tuple(errors)


def sensor_model_config_from_dict(data: dict, source: str = 'sensor model',
                                  seed: Optional[int] = None) -> SensorModelConfig:
    """A SensorModelConfig from a profile mapping (the fields, calibration_errors as a list
    of {camera, translation_m, rotation_deg}); `seed` overrides the profile's."""
    if not isinstance(data, dict):
        raise ValueError(f'{source}: a sensor model profile must be a mapping, got {data!r}')
    known = {f for f in SensorModelConfig.__dataclass_fields__}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f'{source}: unknown sensor model fields {unknown}; known: '
                         f'{sorted(known)}')
    values = dict(data)
    if seed is not None:
        values['seed'] = seed
    values['calibration_errors'] = _calibration_errors(
        values.get('calibration_errors'), int(values.get('seed', 0)), source)
    try:
        return SensorModelConfig(**values)
    except (TypeError, ValueError) as error:
        raise ValueError(f'{source}: {error}') from error


def sensor_model_profiles(path: Optional[Union[str, Path]] = None) -> Dict[str, dict]:
    """The named profiles of a sensor model file (default: config/sensor_model.yaml)."""
    path, profiles = load_config_section(
        path, 'tvf_sim_bridge', 'sensor_model.yaml', 'profiles', 'sensor model config')
    if not isinstance(profiles, dict) or not profiles:
        raise ValueError(f'{path}: a sensor model file needs a non-empty "profiles" mapping')
    return profiles


def load_sensor_model_config(profile: str, path: Optional[Union[str, Path]] = None,
                             seed: Optional[int] = None) -> Optional[SensorModelConfig]:
    """The profile `profile` of the sensor model file; None for 'off' (exact images)."""
    if profile in ('', 'off', 'none'):
        return None
    profiles = sensor_model_profiles(path)
    if profile not in profiles:
        raise ValueError(f'unknown sensor model profile {profile!r}; known: '
                         f'{sorted(profiles)} or off')
    return sensor_model_config_from_dict(profiles[profile] or {}, f'sensor model {profile!r}',
                                         seed)


def add_sensor_model_arguments(parser: argparse.ArgumentParser) -> None:
    """--sensor-model PROFILE and --sensor-seed N, for the CLIs that make a SimWorld."""
    parser.add_argument('--sensor-model', default='off',
                        help='sensor model profile of tvf_sim_bridge/config/sensor_model.yaml '
                             '(off: exact images)')
    parser.add_argument('--sensor-seed', type=int, default=None,
                        help="seed of the sensor model (default: the profile's)")


def sensor_model_from_arguments(args: argparse.Namespace) -> Optional[SensorModelConfig]:
    """The SensorModelConfig that --sensor-model / --sensor-seed ask for (None: off)."""
    return load_sensor_model_config(args.sensor_model, seed=args.sensor_seed)
