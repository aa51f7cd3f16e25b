"""Simulated RGB-D cameras: render a calibrated `CameraModel` with pybullet's tiny renderer.

The cameras are described by config/sim_cameras.yaml, a calibration file of the same form a
real cell has, so the fusion code downstream cannot tell simulated views from real ones.
Rendering turns the optical frame (z forward, x right, y down) into an OpenGL view matrix
and the intrinsics into a projection matrix; the depth buffer becomes metres along the
optical axis, which is what an aligned RGB-D driver publishes. For the heightmap only the
pixels that can see the workspace box matter, so a render can be restricted to that window
(about half of each image here, and about half the rendering time).
"""

from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Tuple, Union

import numpy as np
import pybullet as p

from tvf_perception.camera import CameraIntrinsics, CameraModel, load_calibration
from tvf_perception.config_files import package_config_path
from tvf_perception.workspace import Workspace

# A principal point further than this from the image centre cannot be rendered by a
# symmetric OpenGL frustum.
_PRINCIPAL_POINT_TOLERANCE_PX = 1e-6
# A workspace window is grown by this many pixels beyond the box's projected corners, so
# that rounding never loses a pixel the fusion would use.
WINDOW_MARGIN_PX = 2


def load_sim_cameras(path: Optional[Union[str, Path]] = None) -> List[CameraModel]:
    """The simulated cameras (default: tvf_sim_bridge's config/sim_cameras.yaml)."""
    path = Path(path) if path is not None else package_config_path(
        'tvf_sim_bridge', 'sim_cameras.yaml')
    return load_calibration(path)


def check_renderable(camera: CameraModel) -> None:
    """Raise ValueError unless the camera's principal point is the image centre."""
    k = camera.intrinsics
    if abs(k.cx - k.width / 2) > _PRINCIPAL_POINT_TOLERANCE_PX or \
            abs(k.cy - k.height / 2) > _PRINCIPAL_POINT_TOLERANCE_PX:
        raise ValueError(
            f'camera {camera.name!r}: the simulator renders only a centred principal point '
            f'(cx = {k.width / 2}, cy = {k.height / 2}), got cx = {k.cx}, cy = {k.cy}')
    near, far = camera.depth_range_m
    if not 0 < near < far:
        raise ValueError(
            f'camera {camera.name!r}: rendering needs 0 < near < far, got {near}, {far}')


def view_matrix(camera: CameraModel) -> Tuple[float, ...]:
    """pybullet's (column-major) view matrix of the camera's optical frame in the base frame."""
    optical_in_base = camera.optical_in_base()
    eye = optical_in_base[:3, 3]
    z_axis = optical_in_base[:3, 2]
    y_axis = optical_in_base[:3, 1]
    # OpenGL looks along -z with +y up; the optical frame looks along +z with +y down.
    return p.computeViewMatrix(cameraEyePosition=eye.tolist(),
                               cameraTargetPosition=(eye + z_axis).tolist(),
                               cameraUpVector=(-y_axis).tolist())


@dataclass(frozen=True)
class PixelWindow:
    """A rectangle of image pixels: columns u_min..u_max and rows v_min..v_max, inclusive."""

    u_min: int
    v_min: int
    u_max: int
    v_max: int

    @property
    def width(self) -> int:
        return self.u_max - self.u_min + 1

    @property
    def height(self) -> int:
        return self.v_max - self.v_min + 1


def _projection(intrinsics: CameraIntrinsics, near: float, far: float,
                window: PixelWindow) -> Tuple[float, ...]:
    # The window's own principal point, in its own pixel coordinates.
    cx, cy = intrinsics.cx - window.u_min, intrinsics.cy - window.v_min
    width, height = window.width, window.height
    x_offset = 1.0 - 2.0 * cx / width
    y_offset = 2.0 * (cy + 1.0) / height - 1.0
    rows = np.array([
        [2.0 * intrinsics.fx / width, 0.0, x_offset, 0.0],
        [0.0, 2.0 * intrinsics.fy / height, y_offset, 0.0],
        [0.0, 0.0, -(far + near) / (far - near), -2.0 * far * near / (far - near)],
        [0.0, 0.0, -1.0, 0.0],
    ])
    return tuple(float(v) for v in rows.T.ravel())


def full_window(camera: CameraModel) -> PixelWindow:
    k = camera.intrinsics
    return PixelWindow(0, 0, k.width - 1, k.height - 1)


def projection_matrix(camera: CameraModel, window: Optional[PixelWindow] = None
                      ) -> Tuple[float, ...]:
    """pybullet's (column-major) projection matrix for the camera's intrinsics and depth range,
    rendering the pixels of `window` (default: the whole image).

    The matrix follows the calibration's convention (the centre of pixel column u lies at
    u, cx is where the optical axis meets the image). pybullet's tiny renderer samples
    column u at u but row v at v + 1 (measured by ray casting against rendered depth), so a
    symmetric frustum (fov_y = 2 atan(h / 2 / fy)) would put the axis one row above cy; the
    frustum is shifted by that row.
    """
    check_renderable(camera)
    near, far = camera.depth_range_m
    return _projection(camera.intrinsics, near, far,
                       full_window(camera) if window is None else window)


def workspace_window(camera: CameraModel, workspace: Workspace,
                     margin_px: int = WINDOW_MARGIN_PX) -> Optional[PixelWindow]:
    """The bounding rectangle of the workspace box's image, grown by `margin_px` and clipped
    to the image; None if the box is not (entirely) in front of the camera."""
    k = camera.intrinsics
    optical_in_base = camera.optical_in_base()
    corners = np.array([[x, y, z] for x in (workspace.x_min, workspace.x_max)
                        for y in (workspace.y_min, workspace.y_max)
                        for z in (workspace.z_min, workspace.z_max)])
    in_optical = (corners - optical_in_base[:3, 3]) @ optical_in_base[:3, :3]  # (8, 3)
    if np.any(in_optical[:, 2] <= 0.0):
        return None
    u = k.fx * in_optical[:, 0] / in_optical[:, 2] + k.cx
    v = k.fy * in_optical[:, 1] / in_optical[:, 2] + k.cy
    u_min = max(int(np.floor(u.min())) - margin_px, 0)
    v_min = max(int(np.floor(v.min())) - margin_px, 0)
    u_max = min(int(np.ceil(u.max())) + margin_px, k.width - 1)
    v_max = min(int(np.ceil(v.max())) + margin_px, k.height - 1)
    if u_min > u_max or v_min > v_max:
        return None
    return PixelWindow(u_min, v_min, u_max, v_max)


def depth_buffer_to_metres(depth_buffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """OpenGL's non-linear depth buffer in [0, 1] -> distance along the optical axis (m)."""
    buffer = np.asarray(depth_buffer, dtype=np.float64)
    return (far * near / (far - (far - near) * buffer)).astype(np.float32)


def render_rgbd(client_id: int, camera: CameraModel, window: Optional[PixelWindow] = None
                ) -> Tuple[np.ndarray, np.ndarray]:
    """Render one camera: (h, w, 3) uint8 RGB and (h, w) float32 depth in metres.

    With `window`, only those pixels are rendered (the same values a full render gives
    there); the others get colour 0 and depth NaN ("no data").
    """
    k = camera.intrinsics
    near, far = camera.depth_range_m
    target = full_window(camera) if window is None else window
    _, _, rgba, depth_buffer, _ = p.getCameraImage(
        width=target.width, height=target.height,
        viewMatrix=view_matrix(camera), projectionMatrix=projection_matrix(camera, target),
        shadow=0, renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK,
        physicsClientId=client_id)
    rgba = np.asarray(rgba, dtype=np.uint8).reshape(target.height, target.width, 4)
    depth_buffer = np.asarray(depth_buffer, dtype=np.float32).reshape(
        target.height, target.width)
    depth = depth_buffer_to_metres(depth_buffer, near, far)
    if window is None:
        return np.ascontiguousarray(rgba[:, :, :3]), depth
    color = np.zeros((k.height, k.width, 3), dtype=np.uint8)
    full_depth = np.full((k.height, k.width), np.nan, dtype=np.float32)
    rows = slice(window.v_min, window.v_max + 1)
    cols = slice(window.u_min, window.u_max + 1)
    color[rows, cols] = rgba[:, :, :3]
    full_depth[rows, cols] = depth
    return color, full_depth
