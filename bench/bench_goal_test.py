"""The planner's goal test against the simulator's score: false and missed "goal reached".

    .venv/bin/python bench/bench_goal_test.py [--tasks all] [--seeds 20]
        [--output bench/results/goal_test.json]

For every task and each of `--seeds` test seeds the oracle builds the goal kinematically
and the cameras observe it (the goal map, as tvf-demo captures it). The same scene is then
put into other states, each settled by physics, scored by the simulator (success: every
block within 1 cm, 15 degrees and 5 mm of a target) and observed:

- rebuilt: every block of the goal nudged within the tolerances (xy up to 0.7 cm, yaw up to
  10 degrees): mostly successes that differ from the goal map by a few pixels;
- near_xy: one block moved 1.2 to 2.5 cm (the others where the oracle put them);
- near_yaw: one block turned 20 to 35 degrees;
- partial: the scene before the oracle's last action (one block still to place).

The truth of a state is the simulator's score after settling, not what the perturbation
meant. For each state the goal test's differing-pixel count is recorded at several match
radii, so that any (match radius, max pixels) can be scored from the JSON; the report
gives the shipped test's confusion counts and, per candidate, false "goal reached" (the
test says reached, the score says not: the planner would stop on an unbuilt structure)
and missed "goal reached" (the score says built, the test does not: the planner keeps
going until its step limit). Writes OUTPUT (JSON) and OUTPUT with .md, atomically.
"""

import argparse
import json
import math
from pathlib import Path
import sys
import time
from typing import Any, Dict, List, Sequence

import numpy as np
import pybullet as p
from scipy import ndimage

from tvf_perception.atomic_io import atomic_write_bytes, atomic_write_json
from tvf_planner.learning.dataset import episode_seed
from tvf_planner.runtime.planning_loop import goal_difference, GoalTest
from tvf_sim_bridge.oracle_rollout import run_oracle_episode
from tvf_sim_bridge.scene import scene_rng
from tvf_sim_bridge.tools.cli import refuse
from tvf_sim_bridge.tools.generate_demos import resolve_tasks
from tvf_sim_bridge.world import SimWorld

DEFAULT_OUTPUT = Path('bench/results/goal_test.json')
# The goal test shipped before this measurement: 1 cm match radius, 6 pixels.
PREVIOUS = GoalTest(match_radius_px=2.6, max_pixels=6)
KINDS = ('rebuilt', 'near_xy', 'near_yaw', 'partial')
# Match radii (pixels) at which the differing pixels are counted; max-pixel thresholds tried.
RADII_PX = (1.0, 1.3, 1.6, 2.0, 2.6)
MAX_PIXELS = (0, 2, 4, 6, 8, 12, 16, 24, 32)
PATCH_LIMITS = (0, 2, 4, 6, 8, 10, 12, 14, 16, 20, 24, 32, 48)
NUDGE_XY_M, NUDGE_YAW_RAD = 0.007, math.radians(10)
NEAR_XY_M = (0.012, 0.025)
NEAR_YAW_RAD = (math.radians(20), math.radians(35))


def _set_poses(world: SimWorld, poses: np.ndarray) -> None:
    """Every block to (x, y, z, yaw), at rest, then physics settles them."""
    for body, (x, y, z, yaw) in zip(world.block_ids, poses):
        p.resetBasePositionAndOrientation(
            body, (float(x), float(y), float(z)),
            p.getQuaternionFromEuler((0.0, 0.0, float(yaw))), physicsClientId=world.client_id)
        p.resetBaseVelocity(body, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                            physicsClientId=world.client_id)
    world.settle()


def _perturbed(kind: str, goal: np.ndarray, before_last: np.ndarray,
               rng: np.random.Generator) -> np.ndarray:
    poses = np.array(goal, dtype=np.float64)
    if kind == 'rebuilt':
        radius = NUDGE_XY_M * np.sqrt(rng.uniform(0, 1, len(poses)))
        angle = rng.uniform(0, 2 * math.pi, len(poses))
        poses[:, 0] += radius * np.cos(angle)
        poses[:, 1] += radius * np.sin(angle)
        poses[:, 3] += rng.uniform(-NUDGE_YAW_RAD, NUDGE_YAW_RAD, len(poses))
    elif kind == 'near_xy':
        block = rng.integers(len(poses))
        distance, angle = rng.uniform(*NEAR_XY_M), rng.uniform(0, 2 * math.pi)
        poses[block, 0] += distance * math.cos(angle)
        poses[block, 1] += distance * math.sin(angle)
    elif kind == 'near_yaw':
        block = rng.integers(len(poses))
        poses[block, 3] += rng.choice([-1.0, 1.0]) * rng.uniform(*NEAR_YAW_RAD)
    elif kind == 'partial':
        poses = np.array(before_last, dtype=np.float64)
    else:
        raise ValueError(f'unknown state kind {kind!r}')
    return poses


def patch_sizes(observation, goal, test: GoalTest = GoalTest()) -> Dict[str, int]:
    """Per level, the pixels above the level in one map and not in the other, with no
    tolerance: their total and the largest 8-connected patch, over all levels; also after
    opening away the 1-pixel slivers along block edges."""
    seen, wanted = observation.height_m, goal.height_m
    top = max(float(seen.max()), float(wanted.max()))
    result = {'total': 0, 'largest': 0, 'opened_total': 0, 'opened_largest': 0}
    level = test.first_level_m
    eight = np.ones((3, 3), dtype=bool)
    while level < top:
        differs = (seen > level) != (wanted > level)
        for prefix, mask in (('', differs),
                             ('opened_', ndimage.binary_opening(differs, structure=eight))):
            labels, count = ndimage.label(mask, structure=eight)
            sizes = np.bincount(labels.ravel())[1:] if count else np.zeros(1, int)
            result[prefix + 'total'] += int(mask.sum())
            result[prefix + 'largest'] = max(result[prefix + 'largest'], int(sizes.max()))
        level += test.level_step_m
    return result


def measure_seed(world: SimWorld, spec, seed: int, workspace) -> Dict[str, Any]:
    """The goal and the states of one seed (module docstring), with the pixel counts."""
    rollout = run_oracle_episode(world, spec, scene_rng(spec.name, seed), observe=False)
    if rollout.failure or not rollout.score.success:
        return {'seed': seed, 'skipped': rollout.failure or 'the oracle did not build it'}
    goal_poses = world.block_poses()
    goal = world.observe().observation
    rng = np.random.default_rng([seed, 7])
    states = []
    for kind in KINDS:
        _set_poses(world, _perturbed(kind, goal_poses, rollout.block_poses[-2], rng))
        observation = world.observe().observation
        score = world.score()
        counts = {f'{radius:g}': int(np.count_nonzero(goal_difference(
            observation, goal, GoalTest(match_radius_px=radius)))) for radius in RADII_PX}
        states.append({'kind': kind, 'success': bool(score.success),
                       'matched': len(score.matches), 'differing_pixels': counts,
                       'patches': patch_sizes(observation, goal)})
    return {'seed': seed, 'states': states}


def confusion(states: Sequence[Dict[str, Any]], radius_px: float, max_pixels: int
              ) -> Dict[str, int]:
    """How a goal test (radius, max pixels) fares against the score on `states`."""
    key = f'{radius_px:g}'
    table = {'true_reached': 0, 'false_reached': 0, 'missed_reached': 0, 'true_not': 0}
    for state in states:
        reached = state['differing_pixels'][key] <= max_pixels
        if state['success']:
            table['true_reached' if reached else 'missed_reached'] += 1
        else:
            table['false_reached' if reached else 'true_not'] += 1
    return table


def strict_confusion(states: Sequence[Dict[str, Any]]) -> Dict[str, int]:
    """The shipped (strict) test: reached only when no pixel differs at any level."""
    table = {'true_reached': 0, 'false_reached': 0, 'missed_reached': 0, 'true_not': 0}
    for state in states:
        reached = state['patches']['total'] == 0
        key = ('true_reached' if reached else 'missed_reached') if state['success'] \
            else ('false_reached' if reached else 'true_not')
        table[key] += 1
    return table


def summarise(tasks: Dict[str, List[Dict[str, Any]]], shipped: GoalTest) -> Dict[str, Any]:
    states = [state for seeds in tasks.values() for seed in seeds
              for state in seed.get('states', [])]
    candidates = []
    for radius in RADII_PX:
        for max_pixels in MAX_PIXELS:
            table = confusion(states, radius, max_pixels)
            candidates.append({'metric': f'radius {radius:g} px', 'limit': max_pixels,
                               **table})
    for metric in ('total', 'largest', 'opened_total', 'opened_largest'):
        for limit in PATCH_LIMITS:
            table = {'true_reached': 0, 'false_reached': 0, 'missed_reached': 0,
                     'true_not': 0}
            for state in states:
                reached = state['patches'][metric] <= limit
                key = ('true_reached' if reached else 'missed_reached') if state['success'] \
                    else ('false_reached' if reached else 'true_not')
                table[key] += 1
            candidates.append({'metric': metric, 'limit': limit, **table})
    per_task = {}
    for name, seeds in tasks.items():
        rows = [state for seed in seeds for state in seed.get('states', [])]
        per_task[name] = {
            'seeds': sum(1 for seed in seeds if 'states' in seed),
            'skipped': sum(1 for seed in seeds if 'skipped' in seed),
            'states': {kind: {'scored_success': sum(1 for s in rows if s['kind'] == kind
                                                    and s['success']),
                              'scored_failure': sum(1 for s in rows if s['kind'] == kind
                                                    and not s['success'])}
                       for kind in KINDS},
            'previous': confusion(rows, PREVIOUS.match_radius_px, PREVIOUS.max_pixels),
            'strict': strict_confusion(rows),
            'by_kind': {kind: {'previous': confusion(
                [r for r in rows if r['kind'] == kind], PREVIOUS.match_radius_px,
                PREVIOUS.max_pixels), 'strict': strict_confusion(
                [r for r in rows if r['kind'] == kind])} for kind in KINDS}}
    return {'states': len(states),
            'scored_success': sum(1 for s in states if s['success']),
            'previous_test': {'match_radius_px': PREVIOUS.match_radius_px,
                              'max_pixels': PREVIOUS.max_pixels,
                              **confusion(states, PREVIOUS.match_radius_px,
                                          PREVIOUS.max_pixels)},
            'strict_test': {'match_radius_px': shipped.match_radius_px,
                            'max_pixels': shipped.max_pixels, **strict_confusion(states)},
            'per_task': per_task, 'candidates': candidates}


def markdown(summary: Dict[str, Any], seeds: int) -> str:
    previous, strict = summary['previous_test'], summary['strict_test']
    lines = ["# The goal test against the simulator's score", '',
             f'{summary["states"]} states over {len(summary["per_task"])} tasks x {seeds} test '
             f'seeds ({summary["scored_success"]} scored built by the simulator). Previous '
             f'test: match radius {previous["match_radius_px"]:.2f} px (1 cm), at most '
             f'{previous["max_pixels"]} differing pixels; shipped (strict) test: no differing '
             'pixel. Reached / not: what the test says; false reached = the planner would '
             'stop on an unbuilt structure; missed = it goes on to its step limit.', '',
             '| task | seeds | previous: true reached | false reached | missed | '
             'strict: true reached | false reached | missed |',
             '|---|---:|---:|---:|---:|---:|---:|---:|']
    for name, row in summary['per_task'].items():
        a, b = row['previous'], row['strict']
        lines.append(f'| {name} | {row["seeds"]} | {a["true_reached"]} | {a["false_reached"]} '
                     f'| {a["missed_reached"]} | {b["true_reached"]} | {b["false_reached"]} '
                     f'| {b["missed_reached"]} |')
    lines.append(f'| **all** | | {previous["true_reached"]} | {previous["false_reached"]} | '
                 f'{previous["missed_reached"]} | {strict["true_reached"]} | '
                 f'{strict["false_reached"]} | {strict["missed_reached"]} |')
    lines += ['', 'Candidate tests, fewest false "goal reached" then fewest missed first '
              '(metric: differing pixels at the match radius, or the no-tolerance patches: '
              'total / largest, opened = without 1-pixel edge slivers):', '',
              '| metric | at most | true reached | false reached | missed reached |',
              '|---|---:|---:|---:|---:|']
    ranked = sorted(summary['candidates'],
                    key=lambda c: (c['false_reached'], c['missed_reached']))
    for c in ranked[:12]:
        lines.append(f'| {c["metric"]} | {c["limit"]} | {c["true_reached"]} | '
                     f'{c["false_reached"]} | {c["missed_reached"]} |')
    return '\n'.join(lines) + '\n'


def write(output: Path, payload: Dict[str, Any], seeds: int) -> None:
    atomic_write_json(output, payload)
    atomic_write_bytes(output.with_suffix('.md'), markdown(payload['summary'], seeds).encode())


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--tasks', nargs='+', default=['all'])
    parser.add_argument('--seeds', type=int, default=20, help='test seeds per task')
    parser.add_argument('--output', type=Path, default=DEFAULT_OUTPUT)
    parser.add_argument('--from-json', type=Path, default=None,
                        help='summarise the states of an earlier OUTPUT again, without '
                             'running the simulator')
    args = parser.parse_args(argv)
    if args.from_json is not None:
        payload = json.loads(args.from_json.read_text())
        payload['summary'] = summarise(payload['tasks'], GoalTest())
        write(args.output, payload, payload['seeds_per_task'])
        return 0
    if args.seeds < 1 or args.output.suffix != '.json':
        return refuse('--seeds must be >= 1 and --output a .json file')
    try:
        specs = resolve_tasks(args.tasks)
    except ValueError as error:
        return refuse(error)
    started = time.monotonic()
    tasks: Dict[str, List[Dict[str, Any]]] = {}
    with SimWorld(with_robot=False) as world:
        shipped = GoalTest()
        for spec in specs:
            tasks[spec.name] = [measure_seed(world, spec, episode_seed('test', i),
                                             world.workspace) for i in range(args.seeds)]
            summary = summarise(tasks, shipped)
            payload = {'seeds_per_task': args.seeds, 'radii_px': list(RADII_PX),
                       'kinds': list(KINDS), 'summary': summary, 'tasks': tasks,
                       'wall_time_s': time.monotonic() - started,
                       'complete': spec is specs[-1]}
            write(args.output, payload, args.seeds)
            print(f'{spec.name}: {summary["per_task"][spec.name]}', flush=True)
    print(markdown(summary, args.seeds), end='')
    return 0


if __name__ == '__main__':
    sys.exit(main())
