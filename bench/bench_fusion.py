"""Benchmark `fuse_views`: three 480 x 640 sim cameras into the workspace grid.

The views are rendered analytically (a table plane and a few yawed boxes, ray cast with
the calibration's pinhole model), so the benchmark needs no simulator. The exact
max-height fusion is timed on the exact views; the robust fusion (perception.yaml's, what
the node and the simulator run) on the exact views and on the same views through the
sensor model's d4xx_combined profile (noise, holes, edge effects, one camera off its
calibration). The temporal filter (perception.yaml's, at --temporal-frames) is timed on
the d4xx_combined views of all three cameras: per frame (TemporalDepthFilter.moved + add,
what the node does with every set) and per map (result, then the robust fusion of the
filtered views). Writes bench/results/fusion.json (or --output) atomically.

    .venv/bin/python bench/bench_fusion.py [--runs 100] [--output PATH]
"""

import argparse
from dataclasses import dataclass, replace
import json
import os
from pathlib import Path
import platform
import tempfile
import time
from typing import List, Sequence

import numpy as np

from tvf_perception.camera import CameraModel, load_calibration
from tvf_perception.config_files import package_config_path
from tvf_perception.fusion import (CameraView, fuse_views, load_background_filter,
                                   load_robust_fusion)
from tvf_perception.temporal_filter import load_temporal_filter, TemporalDepthFilter
from tvf_perception.workspace import load_workspace
from tvf_sim_bridge.sensor_model import load_sensor_model_config, SensorModel
from tvf_sim_bridge.world import SIM_ROBOT

DEFAULT_OUTPUT = Path(__file__).resolve().parent / 'results' / 'fusion.json'
TABLE_COLOR = (90, 90, 96)
NO_HIT_DEPTH_M = 10.0  # what a simulator's depth buffer reads where nothing was hit


@dataclass(frozen=True)
class Box:
    """A box standing on the table: centre (x, y) and yaw in the base frame, full sizes."""

    x: float
    y: float
    yaw: float
    size_x: float
    size_y: float
    size_z: float
    color: tuple


def random_scene(rng: np.random.Generator, count: int = 8) -> List[Box]:
    """A stand-like tile and `count` 4 cm blocks at random poses in the workspace centre."""
    boxes = [Box(0.5, 0.0, 0.3, 0.05, 0.15, 0.005, (60, 60, 200))]
    for _ in range(count):
        x, y = rng.uniform(0.32, 0.68), rng.uniform(-0.18, 0.18)
        boxes.append(Box(float(x), float(y), float(rng.uniform(0, np.pi)), 0.04, 0.04,
                         0.04 * int(rng.integers(1, 4)), (220, 40, 40)))
    return boxes


def render_view(camera: CameraModel, boxes: Sequence[Box]) -> CameraView:
    """Exact depth (along the optical axis) and flat colour of the table plane z = 0 and
    the boxes, seen by `camera`."""
    k = camera.intrinsics
    pose = camera.optical_in_base()
    v, u = np.mgrid[0:k.height, 0:k.width]
    rays = np.stack([(u.ravel() - k.cx) / k.fx, (v.ravel() - k.cy) / k.fy,
                     np.ones(u.size)])  # (3, N), unit optical z: the ray parameter is depth
    directions = pose[:3, :3] @ rays  # (3, N)
    origin = pose[:3, 3]
    depth = np.full(u.size, np.inf)
    color = np.zeros((u.size, 3), dtype=np.uint8)
    with np.errstate(divide='ignore', invalid='ignore'):
        table = -origin[2] / directions[2]
    hit = np.isfinite(table) & (table > 0)
    depth[hit] = table[hit]
    color[hit] = TABLE_COLOR
    for box in boxes:
        cos, sin = np.cos(box.yaw), np.sin(box.yaw)
        # Ray in the box frame (centre of its footprint at z = 0, axes along its sides).
        offset = origin - np.array([box.x, box.y, 0.0])
        local_origin = np.array([cos * offset[0] + sin * offset[1],
                                 -sin * offset[0] + cos * offset[1], offset[2]])
        local_dir = np.stack([cos * directions[0] + sin * directions[1],
                              -sin * directions[0] + cos * directions[1], directions[2]])
        low = np.array([-box.size_x / 2, -box.size_y / 2, 0.0])
        high = np.array([box.size_x / 2, box.size_y / 2, box.size_z])
        with np.errstate(divide='ignore', invalid='ignore'):
            t0 = (low[:, None] - local_origin[:, None]) / local_dir
            t1 = (high[:, None] - local_origin[:, None]) / local_dir
        t_enter = np.nanmax(np.minimum(t0, t1), axis=0)
        t_exit = np.nanmin(np.maximum(t0, t1), axis=0)
        hit = (t_enter <= t_exit) & (t_enter > 0) & (t_enter < depth)
        depth[hit] = t_enter[hit]
        color[hit] = box.color
    depth[~np.isfinite(depth)] = NO_HIT_DEPTH_M
    return CameraView(camera=camera, color=color.reshape(k.height, k.width, 3),
                      depth_m=depth.reshape(k.height, k.width).astype(np.float32))


def write_json_atomically(path: Path, payload: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix='.tmp')
    try:
        with os.fdopen(handle, 'w') as stream:
            json.dump(payload, stream, indent=2)
            stream.write('\n')
        os.replace(temporary, path)
    except BaseException:
        os.unlink(temporary)
        raise


def time_fusion(views, workspace, background, runs: int, warmup: int, robust=None) -> dict:
    start = time.perf_counter()
    fused = fuse_views(views, workspace, background, robust)
    cold_ms = 1e3 * (time.perf_counter() - start)  # includes building the ray caches
    for _ in range(warmup):
        fuse_views(views, workspace, background, robust)
    times_ms, cpu_ms = [], []
    for _ in range(runs):
        start, start_cpu = time.perf_counter(), time.process_time()
        fuse_views(views, workspace, background, robust)
        times_ms.append(1e3 * (time.perf_counter() - start))
        cpu_ms.append(1e3 * (time.process_time() - start_cpu))
    return {
        'median_ms': float(np.median(times_ms)),
        # CPU time of this process: what a run costs when other processes share the cores
        # (the wall-clock figures then also count the time spent waiting for one).
        'median_cpu_ms': float(np.median(cpu_ms)),
        'p90_ms': float(np.percentile(times_ms, 90)),
        'min_ms': float(np.min(times_ms)),
        'cold_ms': cold_ms,
        'grid': list(workspace.shape),
        'valid_fraction': float(fused.valid.mean()),
    }


def time_temporal_filter(frames_of_views, workspace, background, robust, runs: int) -> dict:
    """CPU and wall time of the temporal filter over `frames_of_views` (one list of views
    per frame, cycled): per set of frames (moved + add of every camera) and per map
    (result of every camera, then the robust fusion)."""
    cameras = [view.camera for view in frames_of_views[0]]
    config = replace(load_temporal_filter(), frames=len(frames_of_views))
    filters = [TemporalDepthFilter(config) for _ in cameras]
    frame_ms, frame_cpu_ms, map_ms, map_cpu_ms, result_cpu_ms = [], [], [], [], []
    for run in range(runs + 1):
        views = frames_of_views[run % len(frames_of_views)]
        start, start_cpu = time.perf_counter(), time.process_time()
        moved = any(f.moved(v.depth_m, v.camera.depth_range_m) for f, v in zip(filters, views))
        for temporal, view in zip(filters, views):
            temporal.add(view.color, view.depth_m, view.camera.depth_range_m)
        if run:  # the first frame allocates the window
            frame_ms.append(1e3 * (time.perf_counter() - start))
            frame_cpu_ms.append(1e3 * (time.process_time() - start_cpu))
        if moved:
            raise RuntimeError('the temporal filter saw motion in a static scene')
        if run % 5 == 4:
            start, start_cpu = time.perf_counter(), time.process_time()
            filtered = [CameraView(camera, *temporal.result())
                        for camera, temporal in zip(cameras, filters)]
            result_cpu_ms.append(1e3 * (time.process_time() - start_cpu))
            fuse_views(filtered, workspace, background, robust)
            map_ms.append(1e3 * (time.perf_counter() - start))
            map_cpu_ms.append(1e3 * (time.process_time() - start_cpu))
    return {'frames': config.frames, 'per_frame_median_ms': float(np.median(frame_ms)),
            'per_frame_median_cpu_ms': float(np.median(frame_cpu_ms)),
            'result_median_cpu_ms': float(np.median(result_cpu_ms)),
            'per_map_median_ms': float(np.median(map_ms)),
            'per_map_median_cpu_ms': float(np.median(map_cpu_ms)), 'grid': list(workspace.shape)}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--runs', type=int, default=100, help='timed runs (>= 50)')
    parser.add_argument('--warmup', type=int, default=5, help='untimed runs first')
    parser.add_argument('--cells', type=int, default=160,
                        help='grid cells along x for the headline figure (the paper: 160); '
                             'the configured grid is timed as well')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--temporal-frames', type=int, default=8,
                        help='window of the temporal filter timing')
    parser.add_argument('--output', type=Path, default=DEFAULT_OUTPUT)
    args = parser.parse_args(argv)
    if args.runs < 50:
        parser.error(f'--runs must be at least 50, got {args.runs}')

    configured = load_workspace(robot=SIM_ROBOT)  # sim_cameras.yaml's arm: fer_link0
    try:
        headline = replace(configured,
                           pixel_size_m=(configured.x_max - configured.x_min) / args.cells)
    except ValueError as error:
        parser.error(f'--cells {args.cells}: {error}')
    background = load_background_filter()
    cameras = load_calibration(package_config_path('tvf_sim_bridge', 'sim_cameras.yaml'))
    views = [render_view(camera, random_scene(np.random.default_rng(args.seed)))
             for camera in cameras]

    result = time_fusion(views, headline, background, args.runs, args.warmup)
    intrinsics = cameras[0].intrinsics
    robust = load_robust_fusion()
    sensor = SensorModel(load_sensor_model_config('d4xx_combined'))
    noisy = []
    for camera in cameras:
        mounted = render_view(sensor.render_camera(camera),
                              random_scene(np.random.default_rng(args.seed)))
        color, depth = sensor.apply(mounted.color, mounted.depth_m, camera.depth_range_m)
        noisy.append(CameraView(camera=camera, color=color, depth_m=depth))
    mounted_views = [render_view(sensor.render_camera(camera),
                                 random_scene(np.random.default_rng(args.seed)))
                     for camera in cameras]
    sequence = [[CameraView(camera, *sensor.apply(mounted.color, mounted.depth_m,
                                                  camera.depth_range_m))
                 for camera, mounted in zip(cameras, mounted_views)]
                for _ in range(args.temporal_frames)]
    result['temporal_filter_configured_grid'] = time_temporal_filter(
        sequence, configured, background, robust, args.runs)
    result['robust'] = time_fusion(views, headline, background, args.runs, args.warmup, robust)
    result['robust_d4xx_combined'] = time_fusion(noisy, headline, background, args.runs,
                                                 args.warmup, robust)
    result['robust_configured_grid'] = time_fusion(noisy, configured, background, args.runs,
                                                   args.warmup, robust)
    result.update({
        'runs': args.runs,
        'resolution': [intrinsics.height, intrinsics.width],
        'cameras': [camera.name for camera in cameras],
        'configured_grid': time_fusion(views, configured, background, args.runs, args.warmup),
        'cpu_count': os.cpu_count(),
        'numpy': np.__version__,
        'python': platform.python_version(),
    })
    write_json_atomically(args.output, result)
    print(json.dumps(result, indent=2))
    return result


if __name__ == '__main__':
    main()
