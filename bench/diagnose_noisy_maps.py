"""Why the shipped models fail on noisy maps: the same scenes fused from exact and from
perturbed views, compared cell by cell, and the policies' actions on both.

    .venv/bin/python bench/diagnose_noisy_maps.py [--tasks unseen] [--scenes 2] [--seed 1000]
        [--row d4xx_combined] [--variants f1 f8 ...] [--output bench/results/noisy_maps.json]

For each task and scene (test seeds from `--seed`, which should be a validation base disjoint
from the test seeds 0..), two states are observed: the initial scene and the oracle's goal.
The reference map is SimWorld.observe() on exact views (what the clean row of
bench_robustness.py sees); each variant renders the same state through the sensor model
(`--row`) with its temporal frames and robust fusion settings. Per map pair, over the
reference's cells (foreground: higher than the background filter's min_height_m):

- interior: foreground cells whose 8 neighbours are foreground within 1 cm of their height
  (block tops); edge: the other foreground cells (block and stand borders, steps of a stack);
  table: background cells, split into those within 2 cells of the foreground and the rest;
- signed and absolute height error, cells lost (foreground turned background), ghosts
  (background turned foreground) and colour error (mean absolute RGB difference);
- the policies' actions (GCTN's argmax, and TVF-Small's first action) on (clean obs, clean
  goal) against (noisy obs, noisy goal), and for GCTN also with only one of the two noisy:
  pick and place distance (mm), place rotation difference (deg), and whether the pick lands
  on the block the clean pick lands on (a raycast in the simulator).

Writes JSON, a Markdown summary beside it, and one PNG per task (reference and each variant:
colour, height, height error) into a folder named after the output.
"""

import argparse
from dataclasses import replace
from pathlib import Path
import sys

import cv2
import numpy as np
import torch

from tvf_perception.atomic_io import atomic_write_bytes, atomic_write_results
from tvf_perception.fusion import fuse_views
from tvf_planner.learning.dataset import episode_seed
from tvf_planner.search.policies import GctnPolicy, TvfPolicy
from tvf_sim_bridge.oracle_policy import load_sim_policy
from tvf_sim_bridge.oracle_rollout import run_oracle_episode
from tvf_sim_bridge.scene import scene_rng
from tvf_sim_bridge.sensor_model import load_sensor_model_config, SensorModel
from tvf_sim_bridge.tools.evaluate import DEFAULT_GCTN, DEFAULT_VF
from tvf_sim_bridge.tools.generate_demos import resolve_tasks
from tvf_sim_bridge.world import SimWorld

DEFAULT_OUTPUT = Path(__file__).resolve().parent / 'results' / 'noisy_maps.json'
# Variants by name: temporal frames and RobustFusionConfig overrides.
VARIANTS = {
    'f1': (1, {}),
    'f4': (4, {}),
    'f8': (8, {}),
    'f16': (16, {}),
    'f1_band1.5': (1, {'noise_band_factor': 1.5}),
    'f8_band1.5': (8, {'noise_band_factor': 1.5}),
    'f8_band1': (8, {'noise_band_factor': 1.0}),
    'f8_nb3': (8, {'min_neighbors': 3}),
}
STEP_M = 0.01
NEAR_CELLS = 2
PICTURE_SCALE = 4
HEIGHT_MAX_M = 0.15
ERROR_MAX_M = 0.01


def cell_classes(height: np.ndarray, threshold: float):
    """(interior, edge, near table, far table) boolean masks of a reference height map."""
    foreground = height > threshold
    padded = np.pad(height, 1, mode='edge')
    fg_padded = np.pad(foreground, 1, mode='constant', constant_values=False)
    rows, cols = height.shape
    interior = foreground.copy()
    near = np.zeros_like(foreground)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if dr == 0 and dc == 0:
                continue
            shifted = padded[1 + dr:1 + dr + rows, 1 + dc:1 + dc + cols]
            fg_shifted = fg_padded[1 + dr:1 + dr + rows, 1 + dc:1 + dc + cols]
            interior &= fg_shifted & (np.abs(shifted - height) <= STEP_M)
    grown = foreground.copy()
    for _ in range(NEAR_CELLS):
        grown = cv2.dilate(grown.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    near = grown & ~foreground
    return interior, foreground & ~interior, near, ~grown


def map_statistics(reference, test, threshold: float) -> dict:
    """Cell statistics of `test` against `reference` (Observations)."""
    ref_h = reference.height_m.astype(np.float64)
    test_h = test.height_m.astype(np.float64)
    error = test_h - ref_h
    color_error = np.abs(test.color.astype(np.float64) - reference.color.astype(np.float64)
                         ).mean(axis=2)
    interior, edge, near, far = cell_classes(ref_h, threshold)
    test_fg = test_h > threshold
    out = {}
    for name, mask in (('interior', interior), ('edge', edge)):
        n = int(mask.sum())
        out[name] = {
            'cells': n,
            'mean_error_mm': 1000 * float(error[mask].mean()) if n else None,
            'mean_abs_error_mm': 1000 * float(np.abs(error[mask]).mean()) if n else None,
            'p95_abs_error_mm': 1000 * float(np.percentile(np.abs(error[mask]), 95))
            if n else None,
            'lost': int((mask & ~test_fg).sum()),
            'mean_color_error': float(color_error[mask].mean()) if n else None}
    for name, mask in (('near_table', near), ('far_table', far)):
        ghosts = mask & test_fg
        out[name] = {'cells': int(mask.sum()), 'ghosts': int(ghosts.sum()),
                     'ghost_mean_height_mm': 1000 * float(test_h[ghosts].mean())
                     if ghosts.any() else None}
    return out


def _top_body(world: SimWorld, pose) -> int:
    return world._top_hits([(pose.x, pose.y)])[0][0]


def action_comparison(world: SimWorld, clean_action, test_action) -> dict:
    pick = np.hypot(clean_action.pick.x - test_action.pick.x,
                    clean_action.pick.y - test_action.pick.y)
    place = np.hypot(clean_action.place.x - test_action.place.x,
                     clean_action.place.y - test_action.place.y)
    yaw = np.degrees(np.angle(np.exp(1j * (clean_action.place.yaw - test_action.place.yaw))))
    same = _top_body(world, clean_action.pick) == _top_body(world, test_action.pick)
    return {'pick_mm': 1000 * float(pick), 'place_mm': 1000 * float(place),
            'yaw_deg': abs(float(yaw)), 'same_pick_body': bool(same)}


def observe(world: SimWorld, sensor, frames: int, robust):
    """The world's observation through `sensor` (None: exact) with these settings."""
    saved = world.sensor, world.robust
    world.sensor = sensor
    world.robust = robust
    try:
        views = world.render_views(workspace_only=True, frames=frames)
        return fuse_views(views, world.workspace, world.background, world.robust).observation
    finally:
        world.sensor, world.robust = saved


def _panel(observation, reference) -> np.ndarray:
    color = cv2.cvtColor(observation.color, cv2.COLOR_RGB2BGR)
    level = np.clip(observation.height_m / HEIGHT_MAX_M, 0.0, 1.0)
    heights = cv2.applyColorMap(np.round(level * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    error = np.clip((observation.height_m - reference.height_m) / ERROR_MAX_M, -1.0, 1.0)
    diverging = np.full(color.shape, 255, dtype=np.uint8)
    diverging[..., 0] = np.round(255 * (1 - np.maximum(error, 0))).astype(np.uint8)  # B
    diverging[..., 1] = np.round(255 * (1 - np.abs(error))).astype(np.uint8)  # G
    diverging[..., 2] = np.round(255 * (1 + np.minimum(error, 0))).astype(np.uint8)  # R
    stack = np.concatenate([color, heights, diverging], axis=0)
    rows, cols = observation.height_m.shape
    return cv2.resize(stack, (cols * PICTURE_SCALE, 3 * rows * PICTURE_SCALE),
                      interpolation=cv2.INTER_NEAREST)


def _mark(panel, action, workspace) -> None:
    rows = workspace.rows
    for pose, colour in ((action.pick, (255, 160, 0)), (action.place, (0, 0, 255))):
        row, col = workspace.pose_to_pixel(pose)
        for band in range(3):
            centre = (int((col + 0.5) * PICTURE_SCALE),
                      int((row + 0.5 + band * rows) * PICTURE_SCALE))
            cv2.circle(panel, centre, 2 * PICTURE_SCALE, colour, 1, cv2.LINE_AA)


def _labelled(panel, label) -> np.ndarray:
    strip = np.full((18, panel.shape[1], 3), 255, dtype=np.uint8)
    cv2.putText(strip, label, (3, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1,
                cv2.LINE_AA)
    return np.concatenate([strip, panel], axis=0)


def _mean(values):
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def summarise(records: list, variants: list) -> dict:
    summary = {}
    for variant in variants:
        rows = [r['variants'][variant] for r in records]
        maps = [m for r in rows for m in (r['initial'], r['goal'])]
        entry = {}
        for cls in ('interior', 'edge'):
            entry[cls] = {key: _mean([m[cls][key] for m in maps])
                          for key in ('cells', 'mean_error_mm', 'mean_abs_error_mm',
                                      'p95_abs_error_mm', 'lost', 'mean_color_error')}
        for cls in ('near_table', 'far_table'):
            entry[cls] = {'cells': _mean([m[cls]['cells'] for m in maps]),
                          'ghosts': _mean([m[cls]['ghosts'] for m in maps])}
        for policy in ('gctn', 'gctn_obs_only', 'gctn_goal_only', 'tvf-small'):
            actions = [r[policy] for r in rows]
            entry[policy] = {
                'pick_mm_median': float(np.median([a['pick_mm'] for a in actions])),
                'place_mm_median': float(np.median([a['place_mm'] for a in actions])),
                'place_within_1cm': float(np.mean([a['place_mm'] <= 10 for a in actions])),
                'same_pick_body': float(np.mean([a['same_pick_body'] for a in actions])),
                'yaw_within_10deg': float(np.mean([a['yaw_deg'] <= 10 for a in actions]))}
        summary[variant] = entry
    return summary


def markdown(payload: dict) -> str:
    summary = payload['summary']
    lines = ['# Noisy maps against clean maps, cell by cell (bench/diagnose_noisy_maps.py)', '',
             f"Sensor row `{payload['row']}`, {payload['scenes']} scenes per task from base "
             f"seed {payload['seed']} (validation), tasks {', '.join(payload['tasks'])}; "
             'each scene observed at its start and at the oracle goal. Averages per map; '
             'reference: the same state fused from exact views.', '',
             '## Heights', '',
             '| variant | interior err / abs / p95 (mm) | interior lost | edge err / abs / p95 '
             '(mm) | edge lost (of cells) | ghosts near / far | colour err int. / edge |',
             '|---|---|---:|---|---:|---:|---|']
    for name, e in summary.items():
        i, d = e['interior'], e['edge']
        lines.append(
            f"| {name} | {i['mean_error_mm']:+.2f} / {i['mean_abs_error_mm']:.2f} / "
            f"{i['p95_abs_error_mm']:.2f} | {i['lost']:.1f} | {d['mean_error_mm']:+.2f} / "
            f"{d['mean_abs_error_mm']:.2f} / {d['p95_abs_error_mm']:.2f} | {d['lost']:.1f} "
            f"({d['cells']:.0f}) | {e['near_table']['ghosts']:.1f} / "
            f"{e['far_table']['ghosts']:.1f} | {i['mean_color_error']:.1f} / "
            f"{d['mean_color_error']:.1f} |")
    lines += ['', "## Actions against the clean maps' actions", '',
              '| variant | policy (noisy input) | pick dist. median (mm) | same block picked | '
              'place dist. median (mm) | place within 1 cm | yaw within 10 deg |',
              '|---|---|---:|---:|---:|---:|---:|']
    labels = {'gctn': 'GCTN (obs + goal)', 'gctn_obs_only': 'GCTN (obs only)',
              'gctn_goal_only': 'GCTN (goal only)', 'tvf-small': 'TVF-Small (obs + goal)'}
    for name, e in summary.items():
        for policy, label in labels.items():
            a = e[policy]
            lines.append(f"| {name} | {label} | {a['pick_mm_median']:.1f} | "
                         f"{100 * a['same_pick_body']:.0f} % | {a['place_mm_median']:.1f} | "
                         f"{100 * a['place_within_1cm']:.0f} % | "
                         f"{100 * a['yaw_within_10deg']:.0f} % |")
    lines += ['', 'Per task (GCTN obs + goal: same block picked / place within 1 cm, '
              'per variant):', '', '| task | ' + ' | '.join(summary) + ' |',
              '|---|' + '---:|' * len(summary)]
    for task in payload['tasks']:
        rows = [r for r in payload['records'] if r['task'] == task]
        cells = []
        for name in summary:
            acts = [r['variants'][name]['gctn'] for r in rows]
            cells.append(f"{sum(a['same_pick_body'] for a in acts)}/{len(acts)}, "
                         f"{sum(a['place_mm'] <= 10 for a in acts)}/{len(acts)}")
        lines.append(f'| {task} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines) + '\n'


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--tasks', nargs='+', default=['unseen'])
    parser.add_argument('--scenes', type=int, default=2)
    parser.add_argument('--seed', type=int, default=1000)
    parser.add_argument('--row', default='d4xx_combined')
    parser.add_argument('--variants', nargs='+', default=['f1', 'f8'], choices=sorted(VARIANTS))
    parser.add_argument('--output', type=Path, default=DEFAULT_OUTPUT)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    specs = resolve_tasks(args.tasks)
    sensor = SensorModel(load_sensor_model_config(args.row))
    figures = args.output.with_suffix('')
    records = []
    with SimWorld() as world:
        sensor.check_cameras([camera.name for camera in world.cameras])
        gctn = load_sim_policy('gctn', world, gctn_path=DEFAULT_GCTN)
        tvf = load_sim_policy('tvf-small', world, gctn_path=DEFAULT_GCTN, vf_path=DEFAULT_VF)
        assert isinstance(gctn, GctnPolicy) and isinstance(tvf, TvfPolicy)
        threshold = world.background.min_height_m
        for spec in specs:
            pictures = []
            for index in range(args.scenes):
                seed = episode_seed('test', index, args.seed)
                rollout = run_oracle_episode(world, spec, scene_rng(spec.name, seed),
                                             observe=False)
                goal_ref = observe(world, None, 1, world.robust)
                goal_test = {name: observe(world, sensor, VARIANTS[name][0],
                                           replace(world.robust, **VARIANTS[name][1]))
                             for name in args.variants}
                world.reset(spec, scene_rng(spec.name, seed))
                obs_ref = observe(world, None, 1, world.robust)
                obs_test = {name: observe(world, sensor, VARIANTS[name][0],
                                          replace(world.robust, **VARIANTS[name][1]))
                            for name in args.variants}
                tvf.reset()
                clean_gctn = gctn.select_action(obs_ref, goal_ref).action
                clean_tvf = tvf.select_action(obs_ref, goal_ref).action
                record = {'task': spec.name, 'seed': int(seed),
                          'oracle_success': bool(rollout.score.success), 'variants': {}}
                panels = [_panel(obs_ref, obs_ref)]
                _mark(panels[0], clean_gctn, world.workspace)
                panels[0] = _labelled(panels[0], f'{spec.name} {seed} exact')
                for name in args.variants:
                    tvf.reset()
                    noisy = gctn.select_action(obs_test[name], goal_test[name]).action
                    entry = {
                        'initial': map_statistics(obs_ref, obs_test[name], threshold),
                        'goal': map_statistics(goal_ref, goal_test[name], threshold),
                        'gctn': action_comparison(world, clean_gctn, noisy),
                        'gctn_obs_only': action_comparison(
                            world, clean_gctn, gctn.select_action(obs_test[name],
                                                                  goal_ref).action),
                        'gctn_goal_only': action_comparison(
                            world, clean_gctn, gctn.select_action(obs_ref,
                                                                  goal_test[name]).action),
                        'tvf-small': action_comparison(
                            world, clean_tvf, tvf.select_action(obs_test[name],
                                                                goal_test[name]).action)}
                    record['variants'][name] = entry
                    panel = _panel(obs_test[name], obs_ref)
                    _mark(panel, noisy, world.workspace)
                    panels.append(_labelled(panel, f'{args.row} {name}'))
                records.append(record)
                pictures.append(np.concatenate(panels, axis=1))
                print(spec.name, seed, {n: (e['gctn']['same_pick_body'],
                                            round(e['gctn']['place_mm']))
                                        for n, e in record['variants'].items()},
                      file=sys.stderr)
            ok, encoded = cv2.imencode('.png', np.concatenate(pictures, axis=0))
            if ok:
                figures.mkdir(parents=True, exist_ok=True)
                atomic_write_bytes(figures / f'{spec.name}.png', encoded.tobytes())
    payload = {'row': args.row, 'seed': args.seed, 'scenes': args.scenes,
               'tasks': [spec.name for spec in specs], 'variants': {
                   name: {'frames': VARIANTS[name][0], 'robust': VARIANTS[name][1]}
                   for name in args.variants},
               'summary': summarise(records, args.variants), 'records': records}
    text = markdown(payload)
    atomic_write_results(args.output, payload, text)
    print(text, end='')
    return 0


if __name__ == '__main__':
    sys.exit(main())
