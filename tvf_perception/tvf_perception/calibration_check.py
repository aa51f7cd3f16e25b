"""Calibration self-check: each camera's view of the table against its calibration.

The table top is z = 0 of the base frame. Each camera's points near it are fitted with a
plane (tvf_perception.table_plane, the same fit the robust fusion uses); the plane's tilt
and the camera's height offset say how far the calibration is from the camera as mounted:
- tilt_deg: the angle between the fitted table and the horizontal (a camera whose
  calibration is rotated by a degree about a horizontal axis sees a table tilted by a
  degree);
- height_offset_m: how far the table sits above z = 0 once the tilt is taken out by a
  rotation about the optical centre (a camera calibrated 1 cm too high sees the table
  1 cm high).
A plane cannot see a horizontal shift or a turn about the vertical. Those come from the
objects: with blocks in view of every camera, `check_views` registers the re-levelled
cameras against each other on the blocks' tops (tvf_perception.registration); a camera off
the agreeing others by more than `max_horizontal_shift_m` is a warning too, with its
correction. Without blocks, or when no two cameras agree, the check says so and the
horizontal part is left as it is.

A camera past `max_tilt_deg`, `max_height_offset_m` or `max_horizontal_shift_m` is a
warning; one that sees no table is an error. `refine_camera` re-levels a camera to its
table (the pose the plane says) and then applies its horizontal correction, and
`write_refined_calibration` writes the calibration file with the refined poses atomically,
keeping the old file as a backup.
"""

from dataclasses import dataclass, replace
import datetime
from pathlib import Path
import shutil
from typing import Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import yaml

from tvf_perception.atomic_io import atomic_write_bytes
from tvf_perception.camera import CameraModel, matrix_to_quat_xyzw
from tvf_perception.fusion import CameraView, view_points_in_base
from tvf_perception.registration import (CameraRegistration, register_cameras,
                                         RegistrationConfig, shift_matrix)
from tvf_perception.table_plane import fit_table_plane, TablePlane, TablePlaneConfig
from tvf_perception.validation import require_positive_float
from tvf_perception.workspace import Workspace

OK, WARN, ERROR = 'ok', 'warn', 'error'


@dataclass(frozen=True)
class SelfCheckConfig:
    """Warning thresholds of the self-check, how the table plane is found and how the
    cameras are registered against each other."""

    max_tilt_deg: float = 0.5
    max_height_offset_m: float = 0.005
    max_horizontal_shift_m: float = 0.005
    table: TablePlaneConfig = TablePlaneConfig()
    registration: RegistrationConfig = RegistrationConfig()

    def __post_init__(self):
        for name in ('max_tilt_deg', 'max_height_offset_m', 'max_horizontal_shift_m'):
            object.__setattr__(self, name, require_positive_float(
                f'SelfCheckConfig.{name}', getattr(self, name)))
        if not isinstance(self.table, TablePlaneConfig):
            raise ValueError('SelfCheckConfig.table must be a TablePlaneConfig')
        if not isinstance(self.registration, RegistrationConfig):
            raise ValueError('SelfCheckConfig.registration must be a RegistrationConfig')


@dataclass(frozen=True)
class CameraCheck:
    """The self-check of one camera; the numbers are None when it sees no table.
    `horizontal_m`: the (x, y) shift that moves its points onto the cameras that agree
    with each other, when it is off them by more than the threshold (None otherwise, or
    when the registration could not tell, or did not run)."""

    camera: str
    level: str
    tilt_deg: Optional[float]
    height_offset_m: Optional[float]
    residual_m: Optional[float]
    message: str
    plane: Optional[TablePlane] = None
    horizontal_m: Optional[Tuple[float, float]] = None

    @property
    def ok(self) -> bool:
        return self.level == OK


def check_view(view: CameraView, workspace: Workspace,
               config: SelfCheckConfig = SelfCheckConfig()) -> CameraCheck:
    """The self-check of one camera's view (its camera already resolved into the base
    frame)."""
    name = view.camera.name
    points = view_points_in_base(view, workspace, config.table.sample_points)
    plane = fit_table_plane(points, workspace.center, config.table) if points.size else None
    if plane is None:
        return CameraCheck(name, ERROR, None, None, None,
                           f'camera {name!r}: no table plane found within '
                           f'{config.table.max_tilt_deg:g} deg and '
                           f'{config.table.max_offset_m * 100:g} cm of its calibration '
                           f'({points.shape[1]} valid points): lens covered, no depth, or '
                           f'the camera moved')
    origin = view.camera.optical_in_base()[:3, 3]
    tilt, offset = plane.tilt_deg, plane.height_after_leveling(origin)
    numbers_text = (f'table tilt {tilt:.2f} deg, height offset {offset * 1e3:+.1f} mm, '
                    f'residual {plane.residual_m * 1e3:.2f} mm over {plane.inliers} points')
    problems = []
    if tilt > config.max_tilt_deg:
        problems.append(f'tilt above {config.max_tilt_deg:g} deg')
    if abs(offset) > config.max_height_offset_m:
        problems.append(f'height offset above {config.max_height_offset_m * 1e3:g} mm')
    if problems:
        return CameraCheck(name, WARN, tilt, offset, plane.residual_m,
                           f'camera {name!r}: calibration off ({", ".join(problems)}): '
                           f'{numbers_text}; refine it or recalibrate', plane)
    return CameraCheck(name, OK, tilt, offset, plane.residual_m,
                       f'camera {name!r}: {numbers_text}', plane)


def leveled_points(view: CameraView, check: CameraCheck, workspace: Workspace) -> np.ndarray:
    """(3, N) the view's base-frame points once its camera is re-levelled to its table."""
    leveling = check.plane.leveling_transform(view.camera.optical_in_base()[:3, 3])
    points = view_points_in_base(view, workspace)
    return leveling[:3, :3] @ points + leveling[:3, 3:4]


def check_views(views: Sequence[CameraView], workspace: Workspace,
                config: SelfCheckConfig = SelfCheckConfig(),
                register: bool = True) -> List[CameraCheck]:
    """The self-check of every view, in order; with `register`, the cameras that see the
    table are also registered against each other on the objects (module docstring)."""
    checks = [check_view(view, workspace, config) for view in views]
    seen = [(view, check) for view, check in zip(views, checks) if check.plane is not None]
    if not register or len(seen) < 2:
        return checks
    registrations = {result.camera: result for result in register_cameras(
        {view.camera.name: leveled_points(view, check, workspace) for view, check in seen},
        workspace, config.registration)}
    return [_with_registration(check, registrations.get(check.camera), config)
            for check in checks]


def _with_registration(check: CameraCheck, registration: Optional[CameraRegistration],
                       config: SelfCheckConfig) -> CameraCheck:
    if registration is None:
        return check
    level, message = check.level, f'{check.message}; horizontally: {registration.message}'
    off = registration.correction_norm_m is not None and \
        registration.correction_norm_m > config.max_horizontal_shift_m
    if off:
        level = WARN if level == OK else level
        message += (f' (above {config.max_horizontal_shift_m * 1e3:g} mm: refine it or '
                    f'recalibrate)')
    return replace(check, level=level, message=message,
                   horizontal_m=registration.correction_m if off else None)


def refine_camera(camera: CameraModel, check: CameraCheck, base_frame: str) -> CameraModel:
    """`camera` (fixed in `base_frame`) re-levelled to the table its check saw, then moved
    by the check's horizontal correction if it has one."""
    if check.plane is None:
        raise ValueError(f'camera {camera.name!r}: cannot refine without a table plane '
                         f'({check.message})')
    if camera.parent_frame != base_frame:
        raise ValueError(f'camera {camera.name!r}: only cameras fixed in {base_frame!r} are '
                         f'refined, this one rides on {camera.parent_frame!r}')
    pose = camera.optical_in_base()
    leveled = check.plane.leveling_transform(pose[:3, 3]) @ pose
    if check.horizontal_m is not None:
        leveled = shift_matrix(check.horizontal_m) @ leveled
    return CameraModel(name=camera.name, frame_id=camera.frame_id,
                       intrinsics=camera.intrinsics, parent_frame=camera.parent_frame,
                       optical_in_parent=leveled, depth_range_m=camera.depth_range_m)


def write_refined_calibration(path: Union[str, Path], refined: Mapping[str, CameraModel],
                              note: str = '') -> Path:
    """Replace the poses of the `refined` cameras in the calibration file at `path`.

    The old file is first copied beside it as `<name>.<UTC time>.bak` (returned); the new
    one is written atomically. Every other field and camera stays as it was.
    """
    path = Path(path)
    try:
        text = path.read_text()
        data = yaml.safe_load(text)
    except (OSError, yaml.YAMLError) as error:
        raise ValueError(f'{path}: cannot read calibration: {error}') from error
    entries = data.get('cameras') if isinstance(data, dict) else None
    if not isinstance(entries, list):
        raise ValueError(f'{path}: calibration needs a "cameras" list')
    by_name: Dict[str, dict] = {str(entry.get('camera_name')): entry for entry in entries
                                if isinstance(entry, dict)}
    missing = sorted(set(refined) - set(by_name))
    if missing:
        raise ValueError(f'{path}: no camera entries named {missing}')
    for name, camera in refined.items():
        pose = camera.optical_in_parent
        by_name[name]['pose_in_parent'] = {
            'position': [round(float(v), 9) for v in pose[:3, 3]],
            'quat_xyzw': [round(float(v), 12) for v in matrix_to_quat_xyzw(pose[:3, :3])]}
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime('%Y%m%dT%H%M%S.%fZ')
    backup = path.with_name(f'{path.name}.{stamp}.bak')
    shutil.copy2(path, backup)
    header = (f'# Refined by the perception self-check on {stamp} (table re-levelling of '
              f'{sorted(refined)}); previous file: {backup.name}\n')
    if note:
        header += ''.join(f'# {line}\n' for line in note.splitlines())
    atomic_write_bytes(path, (header + yaml.safe_dump(data, sort_keys=False)).encode())
    return backup


def table_residual_m(view: CameraView, workspace: Workspace,
                     config: TablePlaneConfig = TablePlaneConfig()) -> Optional[float]:
    """RMS height (m) above z = 0 of the table points of a view (the table inliers of its
    plane fit), or None without a table: how far the calibration puts the table off."""
    points = view_points_in_base(view, workspace, config.sample_points)
    plane = fit_table_plane(points, workspace.center, config)
    if plane is None:
        return None
    z = points[2]
    inliers = np.abs(z - plane.height_at(points[0], points[1])) <= max(
        config.inlier_bands_m[-1], config.noise_factor * plane.residual_m)
    return float(np.sqrt(np.mean(np.square(z[inliers]))))
