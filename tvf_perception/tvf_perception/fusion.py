"""Fuse calibrated RGB-D views into the orthographic top-down observation of the workspace.

Each depth pixel is back-projected with the pinhole model, moved into the base frame and
binned into the workspace grid through `Workspace.world_to_pixel` (the one owner of that
mapping). Per view, a cell keeps its highest point and that point's colour; views are fused
by the maximum height and by the mean colour over the views that saw the cell. Points are
kept from just below the table (see BELOW_FLOOR_TOLERANCE_M; they count as height 0) up to
z_max.

Pixel convention of the images: integer image coordinates are pixel centres (ROS /
OpenCV), so pixel (row v, column u) looks along ((u - cx) / fx, (v - cy) / fy, 1) in the
optical frame, and a depth value is the distance along the optical axis (z), not along the
ray. Depth that is NaN, infinite, or outside the camera's open depth range (near, far) is
"no data": a simulator's far-plane background and a driver's 0 both fall out that way.

The back-projection rays of a camera, restricted to the pixels that can see the workspace
box at all, are cached per (intrinsics, pose, workspace), so fixed cameras pay for them once.

Robust fusion (`fuse_views(..., robust=RobustFusionConfig())`, what the perception node and
the simulator use) is built for a real RGB-D camera, whose depth is noisy, has holes and
flying pixels, and comes through a calibration that is a few millimetres and a fraction of a
degree off:
- table model per camera: each camera's table plane is fitted to its own points near z = 0
  (tvf_perception.table_plane) and the camera's points are re-levelled onto it (a rotation
  about the optical centre and a vertical shift), so heights are measured from the table
  that camera sees. A camera in which no table is found (covered lens, no valid depth,
  depth at one value, a pose far off) is skipped and reported by name in `cameras`.
- robust per-cell height per camera: the mean of the points within a band of the cell's
  highest point, instead of that single point; its colour is their mean colour. The band is
  `top_band_m`, widened to `noise_band_factor` times the camera's depth noise (the RMS
  residual of its table plane), so that a noisy table averages out while an exact camera
  keeps a stand tile's edge.
- agreement between cameras: where two or more cameras saw a cell, a camera whose height
  is above every other camera's by more than `agreement_m` is outvoted (a flying pixel, a
  block seen through a wrong calibration); the fused height is the point-count weighted
  mean of the cameras within the band of the highest confirmed height, and the colour
  their mean colour.
- isolated-cell clean-up: after the background filter, a foreground cell with fewer than
  `min_neighbors` foreground cells among its 8 neighbours becomes background.
"""

from dataclasses import dataclass
import functools
from pathlib import Path
from typing import Optional, Sequence, Tuple, Union

import numpy as np

from tvf_perception.camera import CameraModel
from tvf_perception.config_files import load_config_section
from tvf_perception.observation import Observation
from tvf_perception.table_plane import fit_table_plane, TablePlane, TablePlaneConfig
from tvf_perception.validation import require_number, require_positive_int
from tvf_perception.workspace import Workspace

# A rigid pose whose rotation is further than this from orthonormal is a broken calibration.
_ROTATION_TOLERANCE = 1e-6
# Pixels within this many pixels of the workspace box's projection are still back-projected:
# the exact in-bounds test runs on every point later, so the margin only guards rounding.
_ROI_MARGIN_PX = 1.0
# The table top is the workspace floor (z_min), so half of its points land a hair below it:
# float32 depth alone scatters them by about 1e-7 m in simulation, sensor noise by
# millimetres. Points this close below z_min are the table and count as height 0; dropping
# them would riddle the table with unseen cells.
BELOW_FLOOR_TOLERANCE_M = 0.002
# Fixed cameras hit the cache every time; a wrist camera adds one entry per capture pose.
_GEOMETRY_CACHE_SIZE = 16
# Colour channels packed into one integer for one bincount (see _robust_view).
_COLOR_SHIFTS = np.array([0, 17, 34], dtype=np.int64)
_COLOR_PACKING = np.left_shift(1, _COLOR_SHIFTS)
_COLOR_FIELD = (1 << 17) - 1
_PACKED_COLOR_MAX_POINTS = _COLOR_FIELD // 255


@dataclass(frozen=True)
class CameraView:
    """One RGB-D capture: the camera (pose already resolved into the base frame), a (h, w, 3)
    uint8 RGB image and a (h, w) float32 depth image in metres along the optical axis."""

    camera: CameraModel
    color: np.ndarray
    depth_m: np.ndarray

    def __post_init__(self):
        if not isinstance(self.camera, CameraModel):
            raise ValueError(f'CameraView.camera must be a CameraModel, got '
                             f'{type(self.camera).__name__}')
        name = self.camera.name
        size = (self.camera.intrinsics.height, self.camera.intrinsics.width)
        color, depth = self.color, self.depth_m
        if not isinstance(color, np.ndarray) or color.dtype != np.uint8 or color.ndim != 3 \
                or color.shape != size + (3,):
            raise ValueError(
                f'camera {name!r}: color must be a {size + (3,)} uint8 RGB array (rgb8; drop '
                f'any alpha channel), got {_describe(color)}')
        if not isinstance(depth, np.ndarray) or depth.dtype != np.float32 or depth.shape != size:
            raise ValueError(
                f'camera {name!r}: depth_m must be a {size} float32 array in metres (32FC1; '
                f'convert 16UC1 millimetres first), got {_describe(depth)}')


@dataclass(frozen=True)
class BackgroundFilter:
    """The real-robot background filter of the paper, as thresholds on a fused cell.

    A cell lower than `min_height_m` above the table, or whose HSV value (max of R, G, B,
    0..255) is below `min_value`, is background: it gets colour 0 and height 0.
    """

    min_height_m: float = 0.0025
    min_value: float = 0.0

    def __post_init__(self):
        for field, high in (('min_height_m', 1.0), ('min_value', 255.0)):
            object.__setattr__(self, field, require_number(
                f'BackgroundFilter.{field}', getattr(self, field), low=0.0, high=high))


@dataclass(frozen=True)
class RobustFusionConfig:
    """The robust fusion's parameters (module docstring).

    table: how each camera's table plane is found (TablePlaneConfig). top_band_m: a cell's
    height in one camera is the mean of its points within this of the cell's highest point,
    or within `noise_band_factor` times the camera's table residual if that is wider.
    agreement_m: a camera higher than every other by more than this is outvoted. min_neighbors: a
    foreground cell needs this many foreground cells among its 8 neighbours (0 = no
    clean-up).
    """

    table: TablePlaneConfig = TablePlaneConfig()
    top_band_m: float = 0.002
    noise_band_factor: float = 3.0
    agreement_m: float = 0.01
    min_neighbors: int = 2

    def __post_init__(self):
        if not isinstance(self.table, TablePlaneConfig):
            raise ValueError(f'RobustFusionConfig.table must be a TablePlaneConfig, got '
                             f'{type(self.table).__name__}')
        for name, high in (('top_band_m', 0.1), ('agreement_m', 0.1),
                           ('noise_band_factor', 10.0)):
            object.__setattr__(self, name, require_number(
                f'RobustFusionConfig.{name}', getattr(self, name), low=0.0, high=high))
        require_positive_int('RobustFusionConfig.min_neighbors', self.min_neighbors, minimum=0,
                             maximum=8)


@dataclass(frozen=True)
class CameraFusionReport:
    """What the fusion made of one camera: whether it was used, the table plane it saw (its
    tilt and height against the calibration; None without robust fusion or without a
    table) and, when skipped, why."""

    camera: str
    used: bool
    plane: Optional[TablePlane] = None
    message: str = ''


@dataclass(frozen=True)
class FusedHeightmap:
    """The fused observation, which cells at least one camera saw a point in, and one report
    per camera (in the order of the views)."""

    observation: Observation
    valid: np.ndarray
    cameras: Tuple[CameraFusionReport, ...] = ()

    @property
    def skipped(self) -> Tuple[CameraFusionReport, ...]:
        """Reports of the cameras that were left out."""
        return tuple(report for report in self.cameras if not report.used)

    def __post_init__(self):
        if not isinstance(self.observation, Observation):
            raise ValueError('FusedHeightmap.observation must be an Observation')
        if not isinstance(self.valid, np.ndarray) or self.valid.dtype != np.bool_ \
                or self.valid.shape != self.observation.shape:
            raise ValueError(f'FusedHeightmap.valid must be a {self.observation.shape} bool '
                             f'array, got {_describe(self.valid)}')


@dataclass(frozen=True)
class _ViewGeometry:
    """Back-projection rays of the pixels of one camera that can see the workspace box.

    `pixels`: (N,) flat image indices, ascending; `origin`: (3,) optical centre in the base
    frame; `directions`: (3, N) base-frame ray directions scaled so that a point at depth d
    along the optical axis is origin + d * direction.
    """

    pixels: np.ndarray
    origin: np.ndarray
    directions: np.ndarray


def _describe(value) -> str:
    if isinstance(value, np.ndarray):
        return f'{value.shape} {value.dtype}'
    return type(value).__name__


def _pose_in_base(camera: CameraModel, workspace: Workspace) -> np.ndarray:
    if camera.parent_frame != workspace.frame_id:
        raise ValueError(
            f'camera {camera.name!r}: pose is given in frame {camera.parent_frame!r}, not the '
            f'workspace frame {workspace.frame_id!r}; resolve it with '
            f'CameraModel.with_parent_pose() at capture time')
    pose = np.asarray(camera.optical_in_base(), dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)) \
            or not np.allclose(pose[3], (0.0, 0.0, 0.0, 1.0)):
        raise ValueError(f'camera {camera.name!r}: optical_in_base() must be a finite 4 x 4 '
                         f'rigid transform, got\n{pose}')
    rotation = pose[:3, :3]
    if not np.allclose(rotation @ rotation.T, np.eye(3), atol=_ROTATION_TOLERANCE) \
            or np.linalg.det(rotation) < 0:
        raise ValueError(f'camera {camera.name!r}: optical_in_base() rotation is not a proper '
                         f'rotation:\n{rotation}')
    near, far = camera.depth_range_m
    if not 0.0 <= near < far:
        raise ValueError(f'camera {camera.name!r}: depth_range_m must be 0 <= near < far, got '
                         f'{camera.depth_range_m}')
    return pose


def _convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise hull (Andrew's monotone chain) of a few 2-D points."""
    ordered = sorted(set(map(tuple, points.tolist())))
    if len(ordered) < 3:
        return np.asarray(ordered, dtype=np.float64).reshape(-1, 2)

    def half(sequence):
        chain = []
        for point in sequence:
            while len(chain) >= 2 and (
                    (chain[-1][0] - chain[-2][0]) * (point[1] - chain[-2][1])
                    - (chain[-1][1] - chain[-2][1]) * (point[0] - chain[-2][0])) <= 0:
                chain.pop()
            chain.append(point)
        return chain[:-1]

    return np.asarray(half(ordered) + half(ordered[::-1]), dtype=np.float64)


def _workspace_pixels(intrinsics, optical_from_base: np.ndarray,
                      workspace: Workspace) -> np.ndarray:
    """Flat indices of the pixels whose rays can meet the workspace box, ascending.

    The box is convex, so while it lies entirely in front of the camera its image is the
    convex hull of its projected corners. Otherwise every pixel is a candidate.
    """
    width, height = intrinsics.width, intrinsics.height
    corners = np.array([[x, y, z, 1.0] for x in (workspace.x_min, workspace.x_max)
                        for y in (workspace.y_min, workspace.y_max)
                        for z in (workspace.z_min - BELOW_FLOOR_TOLERANCE_M, workspace.z_max)])
    in_optical = (optical_from_base @ corners.T)[:3]  # (3, 8)
    if np.any(in_optical[2] <= 1e-9):
        return np.arange(width * height, dtype=np.int64)
    u = intrinsics.fx * in_optical[0] / in_optical[2] + intrinsics.cx
    v = intrinsics.fy * in_optical[1] / in_optical[2] + intrinsics.cy
    u_low = max(int(np.floor(u.min() - _ROI_MARGIN_PX)), 0)
    u_high = min(int(np.ceil(u.max() + _ROI_MARGIN_PX)), width - 1)
    v_low = max(int(np.floor(v.min() - _ROI_MARGIN_PX)), 0)
    v_high = min(int(np.ceil(v.max() + _ROI_MARGIN_PX)), height - 1)
    if u_low > u_high or v_low > v_high:
        return np.zeros(0, dtype=np.int64)
    grid_v, grid_u = np.mgrid[v_low:v_high + 1, u_low:u_high + 1]
    inside = np.ones(grid_u.shape, dtype=bool)
    hull = _convex_hull(np.stack([u, v], axis=1))
    if len(hull) >= 3:
        for start, end in zip(hull, np.roll(hull, -1, axis=0)):
            edge = end - start
            # Signed distance of each pixel centre to the edge, positive inside (CCW hull).
            distance = (edge[0] * (grid_v - start[1]) - edge[1] * (grid_u - start[0])) \
                / np.hypot(edge[0], edge[1])
            inside &= distance >= -_ROI_MARGIN_PX
    return (grid_v[inside] * width + grid_u[inside]).astype(np.int64)


@functools.lru_cache(maxsize=_GEOMETRY_CACHE_SIZE)
def _view_geometry(intrinsics, pose_key: Tuple[float, ...], workspace: Workspace) -> _ViewGeometry:
    optical_in_base = np.asarray(pose_key, dtype=np.float64).reshape(4, 4)
    rotation, origin = optical_in_base[:3, :3], optical_in_base[:3, 3].copy()
    optical_from_base = np.eye(4)
    optical_from_base[:3, :3] = rotation.T
    optical_from_base[:3, 3] = -rotation.T @ origin
    pixels = _workspace_pixels(intrinsics, optical_from_base, workspace)
    v, u = np.divmod(pixels, intrinsics.width)
    rays = np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy,
                     np.ones(len(pixels))])  # (3, N), optical frame, unit z
    directions = np.ascontiguousarray(rotation @ rays)  # (3, N), base frame
    for array in (pixels, origin, directions):
        array.flags.writeable = False
    return _ViewGeometry(pixels=pixels, origin=origin, directions=directions)


def _highest_points(view: CameraView, pose: np.ndarray,
                    workspace: Workspace) -> Tuple[np.ndarray, np.ndarray]:
    """Per cell of one view: the highest point's height (-1 where nothing was seen) and the
    flat image index of that point (-1 where nothing was seen); both (rows * cols,)."""
    camera = view.camera
    geometry = _view_geometry(camera.intrinsics, tuple(pose.ravel().tolist()), workspace)
    # Python floats compare with the float32 depth in float32 (NumPy 2 promotion), so a
    # depth equal to a limit as written is out of range whatever its float32 rounding.
    near, far = (float(limit) for limit in camera.depth_range_m)
    cells = workspace.rows * workspace.cols
    best_height = np.full(cells, -1.0)
    best_pixel = np.full(cells, -1, dtype=np.int64)
    if len(geometry.pixels) == 0:
        return best_height, best_pixel

    depth = view.depth_m.reshape(-1)[geometry.pixels]  # (N,) float32
    origin, directions = geometry.origin, geometry.directions
    with np.errstate(invalid='ignore', over='ignore'):
        # Every candidate pixel at once (gathering the valid ones first costs more). NaN
        # compares false, so NaN, inf and out-of-range depth all drop out of `keep`.
        x = origin[0] + directions[0] * depth
        y = origin[1] + directions[1] * depth
        z = origin[2] + directions[2] * depth
        row, col = workspace.world_to_pixel(x, y)
        keep = np.flatnonzero((depth > near) & (depth < far)
                              & (z >= workspace.z_min - BELOW_FLOOR_TOLERANCE_M)
                              & (z <= workspace.z_max) & workspace.pixel_in_grid(row, col))
    cell = row[keep] * workspace.cols + col[keep]
    height = np.maximum(z[keep] - workspace.z_min, 0.0)
    pixel = geometry.pixels[keep]

    np.maximum.at(best_height, cell, height)
    # Colour of the highest point; exact ties go to the larger image index.
    top = np.flatnonzero(height == best_height[cell])
    np.maximum.at(best_pixel, cell[top], pixel[top])
    return best_height, best_pixel


def view_points_in_base(view: CameraView, workspace: Workspace,
                        max_points: Optional[int] = None) -> np.ndarray:
    """(3, N) base-frame points of a view's valid depth pixels that can see the workspace box
    (at most `max_points`, evenly strided), as the calibration places them."""
    if not isinstance(view, CameraView):
        raise ValueError(f'view must be a CameraView, got {type(view).__name__}')
    pose = _pose_in_base(view.camera, workspace)
    geometry = _view_geometry(view.camera.intrinsics, tuple(pose.ravel().tolist()), workspace)
    near, far = (float(limit) for limit in view.camera.depth_range_m)
    depth = view.depth_m.reshape(-1)[geometry.pixels]
    with np.errstate(invalid='ignore'):
        index = np.flatnonzero((depth > near) & (depth < far))
    if max_points is not None and len(index) > max_points:
        index = index[::-(-len(index) // max_points)]
    return geometry.origin[:, None] + geometry.directions[:, index] * depth[index]


def fuse_views(views: Sequence[CameraView], workspace: Workspace,
               background: Optional[BackgroundFilter] = None,
               robust: Optional[RobustFusionConfig] = None) -> FusedHeightmap:
    """Fuse RGB-D views into the workspace's top-down colour and height map.

    Cells no camera saw get height 0, colour 0 and valid False. With `background`, cells it
    classifies as background get colour 0 and height 0 and stay valid. With `robust`, the
    robust fusion of the module docstring; without, each cell keeps the highest point.
    """
    if not isinstance(workspace, Workspace):
        raise ValueError(f'workspace must be a Workspace, got {type(workspace).__name__}')
    views = list(views)
    if not views:
        raise ValueError('fuse_views needs at least one CameraView, got none')
    for index, view in enumerate(views):
        if not isinstance(view, CameraView):
            raise ValueError(f'views[{index}] must be a CameraView, got {type(view).__name__}')
    if background is not None and not isinstance(background, BackgroundFilter):
        raise ValueError(f'background must be a BackgroundFilter or None, got '
                         f'{type(background).__name__}')
    if robust is not None and not isinstance(robust, RobustFusionConfig):
        raise ValueError(f'robust must be a RobustFusionConfig or None, got '
                         f'{type(robust).__name__}')
    poses = [_pose_in_base(view.camera, workspace) for view in views]  # all checked first
    if robust is not None:
        return _fuse_robust(views, poses, workspace, background, robust)

    cells = workspace.rows * workspace.cols
    height = np.full(cells, -1.0)
    color_sum = np.zeros((cells, 3), dtype=np.int32)
    seen_count = np.zeros(cells, dtype=np.int32)
    for view, pose in zip(views, poses):
        view_height, view_pixel = _highest_points(view, pose, workspace)
        np.maximum(height, view_height, out=height)
        seen = view_pixel >= 0
        # Dense over the cells (unseen ones read pixel 0, then are zeroed): cheaper than
        # fancy-indexing only the seen cells of a 2-D array.
        picked = np.take(view.color.reshape(-1, 3), np.maximum(view_pixel, 0), axis=0)
        np.multiply(picked, seen[:, None], out=picked)
        color_sum += picked
        seen_count += seen

    valid = seen_count > 0
    # Mean colour rounded half up. Exact in float64: a mean of a few integers is either a
    # half-integer, represented exactly, or at least 1 / (2 * views) away from one.
    color = np.floor(color_sum / np.maximum(seen_count, 1)[:, None] + 0.5).astype(np.uint8)
    height = np.where(valid, height, 0.0).astype(np.float32)
    observation = Observation(color=color.reshape(workspace.rows, workspace.cols, 3),
                              height_m=height.reshape(workspace.shape))
    if background is not None:
        observation = apply_background_filter(observation, background)
    return FusedHeightmap(observation=observation, valid=valid.reshape(workspace.shape),
                          cameras=tuple(CameraFusionReport(view.camera.name, True)
                                        for view in views))


def _robust_view(view: CameraView, pose: np.ndarray, workspace: Workspace,
                 config: RobustFusionConfig):
    """One camera's robust cell heights (NaN where unseen), mean colours and point counts,
    all over the cells, its band (m) and its report; heights are None when it is skipped."""
    camera = view.camera
    geometry = _view_geometry(camera.intrinsics, tuple(pose.ravel().tolist()), workspace)
    near, far = (float(limit) for limit in camera.depth_range_m)
    if len(geometry.pixels) == 0:
        return None, None, None, 0.0, CameraFusionReport(camera.name, False, None,
                                                         'sees none of the workspace')
    depth = view.depth_m.reshape(-1)[geometry.pixels]  # (N,) float32
    with np.errstate(invalid='ignore'):
        in_range = (depth > near) & (depth < far)
    valid_index = np.flatnonzero(in_range)
    if len(valid_index) == 0:
        return None, None, None, 0.0, CameraFusionReport(
            camera.name, False, None, f'no valid depth over the workspace (all NaN, 0 or '
            f'outside {near:g}..{far:g} m)')
    origin, directions = geometry.origin, geometry.directions
    sample = valid_index[::-(-len(valid_index) // config.table.sample_points)]
    plane = fit_table_plane(origin[:, None] + directions[:, sample] * depth[sample],
                            workspace.center, config.table)
    if plane is None:
        return None, None, None, 0.0, CameraFusionReport(
            camera.name, False, None, f'no table plane within {config.table.max_tilt_deg:g} '
            f'deg and {config.table.max_offset_m * 100:g} cm of the calibration (lens covered, '
            f'depth at one value, or the camera moved)')
    leveling = plane.leveling_transform(origin)
    origin = leveling[:3, :3] @ origin + leveling[:3, 3]
    directions = leveling[:3, :3] @ directions  # (3, N)
    with np.errstate(invalid='ignore', over='ignore'):
        x = origin[0] + directions[0] * depth
        y = origin[1] + directions[1] * depth
        z = origin[2] + directions[2] * depth
        row, col = workspace.world_to_pixel(x, y)
        keep = np.flatnonzero(in_range & (z >= workspace.z_min - BELOW_FLOOR_TOLERANCE_M)
                              & (z <= workspace.z_max) & workspace.pixel_in_grid(row, col))
    cells = workspace.rows * workspace.cols
    cell = row[keep] * workspace.cols + col[keep]
    height = np.maximum(z[keep] - workspace.z_min, 0.0)
    highest = np.full(cells, -np.inf)
    np.maximum.at(highest, cell, height)
    band = max(config.top_band_m, config.noise_band_factor * plane.residual_m)
    top = np.flatnonzero(height >= highest[cell] - band)
    top_cell = cell[top]
    count = np.bincount(top_cell, minlength=cells)
    seen = count > 0
    mean_height = np.full(cells, np.nan)
    mean_height[seen] = np.bincount(top_cell, weights=height[top], minlength=cells)[seen] \
        / count[seen]
    colors = view.color.reshape(-1, 3)[geometry.pixels[keep[top]]]  # (M, 3) uint8
    if count.max(initial=0) <= _PACKED_COLOR_MAX_POINTS:
        # The three channels summed by one bincount, packed 17 bits apart: exact in
        # float64's 53 bits while a cell has at most _PACKED_COLOR_MAX_POINTS points.
        packed = np.bincount(top_cell, weights=colors.astype(np.int64) @ _COLOR_PACKING,
                             minlength=cells).astype(np.int64)
        sums = (packed[:, None] >> _COLOR_SHIFTS) & _COLOR_FIELD  # (cells, 3)
    else:
        sums = np.stack([np.bincount(top_cell, weights=colors[:, channel], minlength=cells)
                         for channel in range(3)], axis=1)
    mean_color = (sums / np.maximum(count, 1)[:, None]).astype(np.float32)
    return mean_height, mean_color, count, band, CameraFusionReport(camera.name, True, plane)


def _fuse_robust(views, poses, workspace: Workspace, background: Optional[BackgroundFilter],
                 config: RobustFusionConfig) -> FusedHeightmap:
    heights, colors, counts, bands, reports = [], [], [], [], []
    for view, pose in zip(views, poses):
        height, color, count, band, report = _robust_view(view, pose, workspace, config)
        reports.append(report)
        if height is not None:
            heights.append(height)
            colors.append(color)
            counts.append(count)
            bands.append(band)
    if not heights:
        observation = Observation(
            color=np.zeros((workspace.rows, workspace.cols, 3), dtype=np.uint8),
            height_m=np.zeros(workspace.shape, dtype=np.float32))
        return FusedHeightmap(observation=observation,
                              valid=np.zeros(workspace.shape, dtype=bool),
                              cameras=tuple(reports))
    stacked = np.stack(heights)  # (V, cells), NaN where a camera saw nothing
    seen = ~np.isnan(stacked)
    seen_count = seen.sum(axis=0)
    valid = seen_count > 0
    filled = np.where(seen, stacked, -np.inf)  # (V, cells)
    top = filled.max(axis=0)
    if len(heights) > 1:
        # The highest camera alone is outvoted when another camera saw the cell.
        second = filled.copy()
        second[filled.argmax(axis=0), np.arange(filled.shape[1])] = -np.inf
        second = second.max(axis=0)
        with np.errstate(invalid='ignore'):
            outvoted = (seen_count > 1) & (top - second > config.agreement_m)
        top = np.where(outvoted, second, top)
    with np.errstate(invalid='ignore'):
        member = seen & (filled <= top) & (filled >= top - max(bands))  # (V, cells)
    total = np.zeros(len(top))
    height_sum = np.zeros(len(top))
    color_sum = np.zeros((len(top), 3), dtype=np.float32)
    for view_index, (count, color) in enumerate(zip(counts, colors)):
        weight = np.where(member[view_index], count, 0)
        total += weight
        height_sum += weight * np.where(member[view_index], stacked[view_index], 0.0)
        color_sum += weight[:, None].astype(np.float32) * color
    total = np.maximum(total, 1)
    fused = height_sum / total
    color = np.floor(color_sum / total[:, None].astype(np.float32) + 0.5)
    color = np.where(valid[:, None], np.clip(color, 0, 255), 0).astype(np.uint8)
    height = np.where(valid, fused, 0.0).astype(np.float32)
    observation = Observation(color=color.reshape(workspace.rows, workspace.cols, 3),
                              height_m=height.reshape(workspace.shape))
    if background is not None:
        observation = apply_background_filter(observation, background)
        if config.min_neighbors > 0:
            observation = _remove_isolated_cells(observation, config.min_neighbors)
    return FusedHeightmap(observation=observation, valid=valid.reshape(workspace.shape),
                          cameras=tuple(reports))


def _remove_isolated_cells(observation: Observation, min_neighbors: int) -> Observation:
    """Foreground (height > 0) cells with fewer than `min_neighbors` foreground 8-neighbours
    become background."""
    foreground = observation.height_m > 0
    padded = np.pad(foreground, 1).astype(np.int8)
    rows, cols = foreground.shape
    neighbors = sum(padded[1 + dr:1 + dr + rows, 1 + dc:1 + dc + cols]
                    for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0))
    keep = foreground & (neighbors >= min_neighbors)
    return Observation(color=observation.color * keep[..., None],
                       height_m=observation.height_m * keep)


def apply_background_filter(observation: Observation, background: BackgroundFilter) -> Observation:
    """A copy of `observation` with background cells (too low or too dark) set to 0."""
    if not isinstance(observation, Observation):
        raise ValueError(f'observation must be an Observation, got {type(observation).__name__}')
    if not isinstance(background, BackgroundFilter):
        raise ValueError(f'background must be a BackgroundFilter, got '
                         f'{type(background).__name__}')
    color = observation.color
    value = np.maximum(np.maximum(color[..., 0], color[..., 1]), color[..., 2])  # HSV value
    foreground = (observation.height_m >= background.min_height_m) \
        & (value >= background.min_value)
    return Observation(color=color * foreground[..., None],
                       height_m=observation.height_m * foreground)


def load_background_filter(path: Optional[Union[str, Path]] = None) -> BackgroundFilter:
    """Read the background filter (default: tvf_perception's config/perception.yaml)."""
    path, section = load_config_section(
        path, 'tvf_perception', 'perception.yaml', 'background_filter', 'perception config')
    expected = {'min_height_m', 'min_value'}
    if not isinstance(section, dict) or set(section) != expected:
        got = sorted(section) if isinstance(section, dict) else type(section).__name__
        raise ValueError(f'{path}: background_filter needs exactly {sorted(expected)}, got {got}')
    try:
        return BackgroundFilter(**section)
    except ValueError as error:
        raise ValueError(f'{path}: {error}') from error


def load_robust_fusion(path: Optional[Union[str, Path]] = None) -> Optional[RobustFusionConfig]:
    """The robust fusion of a perception config (default: tvf_perception's
    config/perception.yaml); None where its robust_fusion section says enabled: false."""
    path, section = load_config_section(
        path, 'tvf_perception', 'perception.yaml', 'robust_fusion', 'perception config')
    if section is None:
        return None
    if not isinstance(section, dict) or not isinstance(section.get('enabled'), bool):
        raise ValueError(f'{path}: robust_fusion needs enabled: true or false')
    values = dict(section)
    if not values.pop('enabled'):
        return None
    known = set(RobustFusionConfig.__dataclass_fields__)
    table_known = set(TablePlaneConfig.__dataclass_fields__)
    table = values.pop('table', {}) or {}
    unknown = sorted(set(values) - known) + sorted(
        f'table.{name}' for name in set(table) - table_known)
    if unknown or not isinstance(table, dict):
        raise ValueError(f'{path}: robust_fusion has unknown fields {unknown}')
    try:
        if 'inlier_bands_m' in table:
            table['inlier_bands_m'] = tuple(table['inlier_bands_m'])
        return RobustFusionConfig(table=TablePlaneConfig(**table), **values)
    except (TypeError, ValueError) as error:
        raise ValueError(f'{path}: robust_fusion: {error}') from error
