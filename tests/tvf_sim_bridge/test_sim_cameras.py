"""The simulated cameras: projection convention, metric depth and windowed rendering."""

from dataclasses import replace
import math

import numpy as np
import pybullet as p
import pytest

from tvf_sim_bridge.sim_cameras import (depth_buffer_to_metres, load_sim_cameras,
                                        projection_matrix, render_rgbd, workspace_window)


@pytest.fixture(scope='module')
def client():
    """A bare client: a table box with its top at z = 0 and a few tilted boxes on it."""
    client_id = p.connect(p.DIRECT)
    table = p.createCollisionShape(p.GEOM_BOX, halfExtents=(3, 3, 0.01),
                                   physicsClientId=client_id)
    table_visual = p.createVisualShape(p.GEOM_BOX, halfExtents=(3, 3, 0.01),
                                       rgbaColor=(0.6, 0.6, 0.5, 1), physicsClientId=client_id)
    p.createMultiBody(0, table, table_visual, basePosition=(0, 0, -0.01),
                      physicsClientId=client_id)
    rng = np.random.default_rng(3)
    box = p.createCollisionShape(p.GEOM_BOX, halfExtents=(0.03,) * 3, physicsClientId=client_id)
    box_visual = p.createVisualShape(p.GEOM_BOX, halfExtents=(0.03,) * 3,
                                     rgbaColor=(0.9, 0.1, 0.1, 1), physicsClientId=client_id)
    for _ in range(12):
        p.createMultiBody(0, box, box_visual,
                          basePosition=(rng.uniform(0.3, 0.7), rng.uniform(-0.2, 0.2),
                                        rng.uniform(0.0, 0.15)),
                          baseOrientation=p.getQuaternionFromEuler(rng.uniform(0, 6, 3)),
                          physicsClientId=client_id)
    yield client_id
    p.disconnect(physicsClientId=client_id)


@pytest.fixture(scope='module')
def cameras():
    return {camera.name: camera for camera in load_sim_cameras()}


def _ray_depths(client_id, camera, rows, cols):
    """Ground truth by ray casting along the calibrated pixel rays: depth along the axis."""
    k = camera.intrinsics
    pose = camera.optical_in_base()
    rays = np.stack([(cols - k.cx) / k.fx, (rows - k.cy) / k.fy, np.ones(len(rows))], axis=1)
    directions = rays @ pose[:3, :3].T  # unit z in the optical frame
    reach = 3.0
    starts = [pose[:3, 3].tolist()] * len(rows)
    ends = (pose[:3, 3] + reach * directions).tolist()
    hits = p.rayTestBatch(starts, ends, physicsClientId=client_id)
    return np.array([hit[2] * reach for hit in hits])


def test_depth_buffer_conversion_is_the_inverse_of_the_opengl_mapping():
    near, far = 0.01, 10.0
    distances = np.array([0.02, 0.5, 1.0, 3.0, 9.0])
    buffer = (far + near - 2 * far * near / distances) / (far - near) * 0.5 + 0.5
    assert np.allclose(depth_buffer_to_metres(buffer, near, far), distances, rtol=1e-5)


def test_front_camera_centre_depth_is_the_analytic_distance_to_the_table(client, cameras):
    camera = cameras['front']
    _, depth = render_rgbd(client, camera)
    pose = camera.optical_in_base()
    axis, eye = pose[:3, 2], pose[:3, 3]
    analytic = -eye[2] / axis[2]  # the optical axis meets the plane z = 0
    assert 0.9 < analytic < 1.2
    k = camera.intrinsics
    assert depth[int(k.cy), int(k.cx)] == pytest.approx(analytic, abs=2e-4)


@pytest.mark.parametrize('name', ['front', 'left', 'right'])
def test_rendered_depth_follows_the_calibrated_pixel_rays(client, cameras, name):
    # A one-pixel shift of the principal point would move these depths by millimetres.
    camera = cameras[name]
    _, depth = render_rgbd(client, camera)
    rng = np.random.default_rng(0)
    rows = rng.integers(0, camera.intrinsics.height, 400)
    cols = rng.integers(0, camera.intrinsics.width, 400)
    error = np.abs(depth[rows, cols] - _ray_depths(client, camera, rows, cols))
    assert np.median(error) < 5e-5
    assert np.quantile(error, 0.95) < 5e-4  # box edges may fall either side


def test_workspace_window_render_equals_the_full_render_inside(client, cameras, workspace):
    camera = cameras['left']
    window = workspace_window(camera, workspace)
    assert 0 < window.width < camera.intrinsics.width
    assert 0 < window.height <= camera.intrinsics.height
    full_color, full_depth = render_rgbd(client, camera)
    color, depth = render_rgbd(client, camera, window)
    inside = (slice(window.v_min, window.v_max + 1), slice(window.u_min, window.u_max + 1))
    assert np.mean(color[inside] == full_color[inside]) > 0.999
    assert np.nanmax(np.abs(depth[inside] - full_depth[inside])) < 2e-4
    outside = np.ones(depth.shape, dtype=bool)
    outside[inside] = False
    assert np.all(np.isnan(depth[outside])) and not np.any(color[outside])


def test_the_window_holds_every_corner_of_the_workspace_box(cameras, workspace):
    for camera in cameras.values():
        window = workspace_window(camera, workspace)
        k = camera.intrinsics
        pose = camera.optical_in_base()
        for x in (workspace.x_min, workspace.x_max):
            for y in (workspace.y_min, workspace.y_max):
                for z in (workspace.z_min, workspace.z_max):
                    point = (np.array([x, y, z]) - pose[:3, 3]) @ pose[:3, :3]
                    u = k.fx * point[0] / point[2] + k.cx
                    v = k.fy * point[1] / point[2] + k.cy
                    assert window.u_min <= u <= window.u_max
                    assert window.v_min <= v <= window.v_max


def test_off_centre_principal_point_is_refused(cameras):
    camera = cameras['front']
    shifted = replace(camera, intrinsics=replace(camera.intrinsics, cx=300.0))
    with pytest.raises(ValueError, match='principal point'):
        projection_matrix(shifted)


def test_projection_matches_the_field_of_view_of_the_intrinsics(cameras):
    camera = cameras['front']
    k = camera.intrinsics
    matrix = np.reshape(projection_matrix(camera), (4, 4)).T  # pybullet is column-major
    fov_y = 2 * math.atan(k.height / 2 / k.fy)
    assert matrix[1, 1] == pytest.approx(1 / math.tan(fov_y / 2))
    assert matrix[0, 0] == pytest.approx(2 * k.fx / k.width)
