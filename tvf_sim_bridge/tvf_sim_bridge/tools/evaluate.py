"""tvf-evaluate: success and progress of a policy on the test episodes of the block tasks.

An episode for test seed s (`dataset.episode_seed('test', i, base_seed)`): the oracle
builds the task from `scene_rng(task, s)`; its final observation is the goal (seeds whose
oracle rollout fails are skipped, as the demo generator skips them). The world is then
reset from a fresh `scene_rng(task, s)`, the same initial scene, and the policy acts for at
most num_blocks steps, observing before each step; the structure is scored after each
step and the episode stops on success. The final score gives success and progress.

How an action is executed (`--execution`): 'carry' (the default) moves the picked block
rigidly and lets physics settle it (SimWorld.pick_and_place); 'arm' runs the executor's
own pick-and-place on the simulated Panda without ROS (tvf_sim_bridge.arm_execution): tip
heights from the observed height map as the planner node computes them, jerk-limited
trajectories, suction, the hand's collisions. The ROS graph executes as 'arm' does.

    tvf-evaluate --policy tvf-large --gctn models/gctn.pt --vf models/vf.pt \\
        --tasks unseen --episodes 20 --output results/tvf-large [--pictures] [--execution arm]

writes DIR/results.json (per task: success rate, mean progress, per-episode details,
per-step planning times) and DIR/results.md (a table like the paper's), and with
--pictures one PNG per episode: the goal, each observation with its action, and under
each real observation the one the policy imagined (TVF).
"""

import argparse
from contextlib import ExitStack
from pathlib import Path
import sys
import time
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple

import cv2
import numpy as np
from tqdm import tqdm

from tvf_perception.atomic_io import (atomic_write_bytes, atomic_write_json, check_output_dir,
                                      check_output_file, remove_stale_temp_files)
from tvf_perception.observation import Observation
from tvf_perception.workspace import PickPlace, Workspace
from tvf_planner.learning.dataset import episode_seed
from tvf_planner.models.shipped import default_gctn_path, default_vf_path
from tvf_planner.runtime.planning_loop import tip_heights
from tvf_planner.search.goal_alignment import ALIGN_TO_GOAL
from tvf_planner.search.policies import NoActionError, Policy, POLICY_NAMES, TVF_VARIANTS
from tvf_planner.search.proposals import REFINE_ROTATION
from tvf_sim_bridge.arm_execution import SimulatedArmExecutor
from tvf_sim_bridge.oracle_policy import load_sim_policy
from tvf_sim_bridge.oracle_rollout import run_oracle_episode
from tvf_sim_bridge.scene import scene_rng
from tvf_sim_bridge.sensor_model import add_sensor_model_arguments, sensor_model_from_arguments
from tvf_sim_bridge.tasks import SPLITS, TaskSpec
from tvf_sim_bridge.tools.cli import refuse
from tvf_sim_bridge.tools.generate_demos import MAX_CONSECUTIVE_REJECTIONS, resolve_tasks
from tvf_sim_bridge.world import SimWorld

# The shipped checkpoints, found as the planner node finds them (tvf_planner.models.shipped).
DEFAULT_GCTN = default_gctn_path()
DEFAULT_VF = default_vf_path()
# Pictures: each map is drawn this many times larger, heights on a fixed colour scale.
PICTURE_SCALE = 3
PICTURE_HEIGHT_MAX_M = 0.15

# execute(world, observation, action) -> (whether the block was picked / the run went
# through, what went wrong).
Execution = Callable[[SimWorld, Observation, PickPlace], Tuple[bool, str]]


def execute_by_carry(world: SimWorld, observation: Observation,
                     action: PickPlace) -> Tuple[bool, str]:
    outcome = world.pick_and_place(action)
    return bool(outcome.picked), outcome.message


class ArmExecution:
    """Execution on the simulated arm: the planner node's tip heights, the executor's run."""

    def __init__(self, arm: SimulatedArmExecutor):
        self.arm = arm

    def __call__(self, world: SimWorld, observation: Observation,
                 action: PickPlace) -> Tuple[bool, str]:
        try:
            heights = tip_heights(observation.height_m, action, world.workspace)
        except ValueError as error:
            return False, str(error)
        outcome = self.arm.execute(action, heights.pick_m, heights.place_m)
        return outcome.succeeded, outcome.reason


EXECUTIONS = ('carry', 'arm')


def timing_summary(times_s: Sequence[float]) -> Dict[str, Any]:
    """Median, p10, p90 and mean of per-step times (None when there are no steps)."""
    times = np.asarray(times_s, dtype=np.float64)
    if times.size == 0:
        return {'steps': 0, 'median_s': None, 'p10_s': None, 'p90_s': None, 'mean_s': None}
    p10, median, p90 = np.percentile(times, [10, 50, 90])
    return {'steps': int(times.size), 'median_s': float(median), 'p10_s': float(p10),
            'p90_s': float(p90), 'mean_s': float(times.mean())}


def _pose_list(pose) -> List[float]:
    return [float(pose.x), float(pose.y), float(pose.yaw)]


def oracle_goal(world: SimWorld, spec: TaskSpec, seed: int) -> Tuple[Optional[Observation], str]:
    """The goal observation of test seed `seed`, or (None, why) if the oracle fails there."""
    rollout = run_oracle_episode(world, spec, scene_rng(spec.name, seed), random_actions=0,
                                 observe=True)
    if not rollout.score.success:
        return None, rollout.failure or f'oracle reached progress {rollout.score.progress:.2f}'
    return rollout.observations[-1], ''


def run_episode(policy: Policy, world: SimWorld, spec: TaskSpec, seed: int,
                goal: Observation, execute: Execution = execute_by_carry
                ) -> Tuple[Dict[str, Any], Dict[str, list]]:
    """One policy rollout from the initial scene of `seed`, each action run by `execute`;
    returns its JSON details and the frames for a picture (observations, imagined next
    observations, actions)."""
    world.reset(spec, scene_rng(spec.name, seed))
    policy.reset()
    frames: Dict[str, list] = {'observations': [], 'imagined': [], 'actions': []}
    steps: List[Dict[str, Any]] = []
    score = world.score()
    stop_reason = 'step budget used'
    for step in range(spec.num_blocks):
        observation = world.observe().observation
        frames['observations'].append(observation)
        started = time.perf_counter()
        try:
            plan = policy.select_action(observation, goal)
        except NoActionError as error:
            frames['observations'].pop()  # the final observation is appended below
            stop_reason = f'no action: {error}'
            break
        planning_time = time.perf_counter() - started
        picked, message = execute(world, observation, plan.action)
        score = world.score()
        frames['imagined'].append(plan.imagined_next)
        frames['actions'].append(plan.action)
        steps.append({'step': step, 'pick': _pose_list(plan.action.pick),
                      'place': _pose_list(plan.action.place),
                      'pick_px': list(world.workspace.pose_to_pixel(plan.action.pick)),
                      'place_px': list(world.workspace.pose_to_pixel(plan.action.place)),
                      'picked': bool(picked), 'message': message,
                      'planning_time_s': planning_time, 'progress': float(score.progress),
                      'info': plan.info})
        if score.success:
            stop_reason = 'success'
            break
    frames['observations'].append(world.observe().observation)
    details = {'seed': int(seed), 'success': bool(score.success),
               'progress': float(score.progress), 'num_steps': len(steps),
               'stop_reason': stop_reason, 'steps': steps}
    return details, frames


def evaluate_policy(policy: Policy, tasks: Sequence[TaskSpec], episodes: int, world: SimWorld,
                    base_seed: int = 0, pictures_dir: Optional[Path] = None,
                    progress: Optional[tqdm] = None,
                    execution: str = 'carry') -> Dict[str, Any]:
    """Run `episodes` test episodes of every task (module docstring) and summarise them.

    `world` is the one simulated world the goals are built and the policy acts in (an
    `OraclePolicy` must read this same world). Returns the results dict that
    `write_results` stores; `pictures_dir` gets one PNG per episode. `execution` names how
    actions are run (EXECUTIONS; 'arm' needs a world with a robot).
    """
    if execution not in EXECUTIONS:
        raise ValueError(f'execution must be one of {list(EXECUTIONS)}, got {execution!r}')
    if execution == 'arm' and not world.has_robot:
        raise ValueError("execution 'arm' needs a SimWorld made with with_robot=True")
    with ExitStack() as stack:
        execute: Execution = execute_by_carry
        if execution == 'arm':
            execute = ArmExecution(stack.enter_context(SimulatedArmExecutor(world)))
        return _evaluate(policy, tasks, episodes, world, base_seed, pictures_dir, progress,
                         execution, execute)


def _evaluate(policy: Policy, tasks: Sequence[TaskSpec], episodes: int, world: SimWorld,
              base_seed: int, pictures_dir: Optional[Path], progress: Optional[tqdm],
              execution: str, execute: Execution) -> Dict[str, Any]:
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f'episodes must be an integer >= 1, got {episodes!r}')
    if base_seed < 0:
        raise ValueError(f'base seed must be >= 0, got {base_seed}')
    if not tasks:
        raise ValueError('need at least one task, got none')
    started = time.monotonic()
    results: Dict[str, Any] = {'policy': policy.name, 'episodes_per_task': episodes,
                               'base_seed': int(base_seed), 'execution': execution,
                               'tasks': {}}
    all_times: List[float] = []
    for spec in tasks:
        if progress is not None:
            progress.set_postfix_str(spec.name)
        task_started = time.monotonic()
        details: List[Dict[str, Any]] = []
        skipped: Dict[str, str] = {}
        index = consecutive_skips = 0
        while len(details) < episodes:
            seed = episode_seed('test', index, base_seed)
            index += 1
            goal, why = oracle_goal(world, spec, seed)
            if goal is None:
                skipped[str(seed)] = why
                consecutive_skips += 1
                if consecutive_skips >= MAX_CONSECUTIVE_REJECTIONS:
                    raise RuntimeError(f'{spec.name}: the oracle failed {consecutive_skips} '
                                       f'test seeds in a row; last: {why}')
                continue
            consecutive_skips = 0
            episode, frames = run_episode(policy, world, spec, seed, goal, execute)
            details.append(episode)
            if pictures_dir is not None:
                picture = rollout_picture(goal, frames, world.workspace)
                write_picture(Path(pictures_dir) / f'{spec.name}_seed{seed:06d}.png', picture)
            if progress is not None:
                progress.update(1)
        times = [s['planning_time_s'] for e in details for s in e['steps']]
        all_times.extend(times)
        results['tasks'][spec.name] = {
            'split': spec.split, 'num_blocks': spec.num_blocks, 'episodes': len(details),
            'success_rate': float(np.mean([e['success'] for e in details])),
            'mean_progress': float(np.mean([e['progress'] for e in details])),
            'planning_time_s': timing_summary(times), 'skipped_seeds': skipped,
            'wall_time_s': time.monotonic() - task_started, 'episodes_detail': details}
    results['averages'] = split_averages(results['tasks'])
    results['planning_time_s'] = timing_summary(all_times)
    results['wall_time_s'] = time.monotonic() - started
    return results


# Result keys that are summaries of the tasks, recomputed when runs are combined.
_TASK_SUMMARIES = ('tasks', 'averages', 'planning_time_s', 'wall_time_s')


def combine_task_results(first: Mapping[str, Any], second: Mapping[str, Any]
                         ) -> Dict[str, Any]:
    """One policy's results from two runs over disjoint tasks (say the training and the
    unseen tasks in two processes) as if from one: the tasks of both, the split averages
    and the planning-time summary recomputed from the episodes, the wall times added.
    Runs that differ in anything else (policy, seeds, episodes, checkpoints, execution,
    search settings), or share a task, are refused with ValueError."""
    settings = [{key: value for key, value in run.items() if key not in _TASK_SUMMARIES}
                for run in (first, second)]
    if settings[0] != settings[1]:
        differing = sorted(key for key in set(settings[0]) | set(settings[1])
                           if settings[0].get(key) != settings[1].get(key))
        raise ValueError(f'cannot combine runs that differ in {differing}')
    shared = sorted(set(first['tasks']) & set(second['tasks']))
    if shared:
        raise ValueError(f'cannot combine runs that both hold tasks {shared}')
    tasks = {**first['tasks'], **second['tasks']}
    times = [step['planning_time_s'] for task in tasks.values()
             for episode in task['episodes_detail'] for step in episode['steps']]
    return {**settings[0], 'tasks': tasks, 'averages': split_averages(tasks),
            'planning_time_s': timing_summary(times),
            'wall_time_s': float(first['wall_time_s']) + float(second['wall_time_s'])}


def split_averages(task_results: Mapping[str, Mapping[str, Any]]) -> Dict[str, Any]:
    """Per split ('train', 'unseen'): the mean over its tasks of success rate and progress."""
    averages = {}
    for split in SPLITS:
        rows = [r for r in task_results.values() if r['split'] == split]
        if rows:
            averages[split] = {
                'tasks': len(rows),
                'success_rate': float(np.mean([r['success_rate'] for r in rows])),
                'mean_progress': float(np.mean([r['mean_progress'] for r in rows]))}
    return averages


def _percent(value: Optional[float]) -> str:
    return '-' if value is None else f'{100.0 * value:.1f}'


def results_markdown(results_by_policy: Mapping[str, Mapping[str, Any]]) -> str:
    """A Markdown table laid out like the paper's: tasks as rows grouped by split, each
    followed by its split average; per policy a success % and a progress % column."""
    names = list(results_by_policy)
    if not names:
        raise ValueError('need the results of at least one policy')
    first = results_by_policy[names[0]]
    header = '| split | task | ' + ' | '.join(
        f'{name} success % | {name} progress %' for name in names) + ' |'
    lines = [header, '|---|---|' + '---:|---:|' * len(names)]
    for split in SPLITS:
        tasks = [t for t, r in first['tasks'].items() if r['split'] == split]
        if not tasks:
            continue
        for task in tasks:
            cells = []
            for name in names:
                row = results_by_policy[name]['tasks'].get(task)
                cells += [_percent(row and row['success_rate']),
                          _percent(row and row['mean_progress'])]
            lines.append(f'| {split} | {task} | ' + ' | '.join(cells) + ' |')
        cells = []
        for name in names:
            average = results_by_policy[name]['averages'].get(split, {})
            cells += [f'**{_percent(average.get("success_rate"))}**',
                      f'**{_percent(average.get("mean_progress"))}**']
        lines.append(f'| {split} | **average** | ' + ' | '.join(cells) + ' |')
    episodes = first['episodes_per_task']
    lines.append('')
    lines.append(f'{episodes} test episodes per task, base seed {first["base_seed"]}; '
                 f'averages are over the tasks of a split.')
    timing = [f'{name} {_seconds(results_by_policy[name]["planning_time_s"])}'
              for name in names]
    lines.append('Planning time per step, median (p10-p90): ' + '; '.join(timing) + '.')
    return '\n'.join(lines) + '\n'


def _seconds(summary: Mapping[str, Any]) -> str:
    if not summary.get('steps'):
        return 'no steps'
    return f'{summary["median_s"]:.3f} s ({summary["p10_s"]:.3f}-{summary["p90_s"]:.3f})'


def write_results(output_dir: Path, results_by_policy: Mapping[str, Mapping[str, Any]],
                  stem: str = 'results') -> Tuple[Path, Path]:
    """DIR/<stem>.json (one policy's results as is, several keyed by name) and <stem>.md."""
    output_dir = Path(output_dir)
    json_path, md_path = output_dir / f'{stem}.json', output_dir / f'{stem}.md'
    values = list(results_by_policy.values())
    atomic_write_json(json_path, values[0] if len(values) == 1 else dict(results_by_policy))
    atomic_write_bytes(md_path, results_markdown(results_by_policy).encode())
    return json_path, md_path


# --- pictures -----------------------------------------------------------------------------
def _panel(observation: Optional[Observation], shape: Tuple[int, int]) -> np.ndarray:
    """Colour above height (BGR), scaled up; a grey blank without an observation."""
    scale = PICTURE_SCALE
    height, width = shape
    if observation is None:
        return np.full((2 * height * scale, width * scale, 3), 64, dtype=np.uint8)
    color = cv2.cvtColor(observation.color, cv2.COLOR_RGB2BGR)
    level = np.clip(observation.height_m / PICTURE_HEIGHT_MAX_M, 0.0, 1.0)
    heights = cv2.applyColorMap(np.round(level * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    both = np.concatenate([color, heights], axis=0)
    return cv2.resize(both, (width * scale, 2 * height * scale),
                      interpolation=cv2.INTER_NEAREST)


def _labelled(panel: np.ndarray, label: str) -> np.ndarray:
    strip = np.full((18, panel.shape[1], 3), 255, dtype=np.uint8)
    cv2.putText(strip, label, (3, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1,
                cv2.LINE_AA)
    return np.concatenate([strip, panel], axis=0)


def _draw_action(panel: np.ndarray, action: PickPlace, workspace: Workspace) -> None:
    """Pick as a circle, place as a cross, on the colour half of a panel (in place)."""
    scale = PICTURE_SCALE
    for pose, marker in ((action.pick, None), (action.place, cv2.MARKER_CROSS)):
        row, col = workspace.pose_to_pixel(pose)
        centre = (int((col + 0.5) * scale), int((row + 0.5) * scale))
        if marker is None:
            cv2.circle(panel, centre, 2 * scale, (255, 160, 0), 1, cv2.LINE_AA)
        else:
            cv2.drawMarker(panel, centre, (0, 220, 0), marker, 4 * scale, 1, cv2.LINE_AA)


def rollout_picture(goal: Observation, frames: Mapping[str, list],
                    workspace: Workspace) -> np.ndarray:
    """One BGR image of a rollout: top row the goal and each real observation (with the
    action taken from it), bottom row under each real observation the imagined one that
    predicted it (only when the policy imagines)."""
    shape = goal.shape
    observations, imagined, actions = (frames['observations'], frames['imagined'],
                                       frames['actions'])
    top = [_labelled(_panel(goal, shape), 'goal')]
    for index, observation in enumerate(observations):
        panel = _panel(observation, shape)
        if index < len(actions):
            _draw_action(panel, actions[index], workspace)
        top.append(_labelled(panel, f't={index}'))
    rows = [np.concatenate(top, axis=1)]
    if any(image is not None for image in imagined):
        bottom = [_labelled(_panel(None, shape), '')] * 2
        bottom += [_labelled(_panel(image, shape), f'imagined t={index + 1}')
                   for index, image in enumerate(imagined)]
        bottom += [_labelled(_panel(None, shape), '')] * (len(top) - len(bottom))
        rows.append(np.concatenate(bottom, axis=1))
    return np.concatenate(rows, axis=0)


def write_picture(path: Path, image: np.ndarray) -> None:
    """PNG-encode `image` and write it atomically."""
    ok, encoded = cv2.imencode('.png', image)
    if not ok:
        raise ValueError(f'{path}: could not encode a {image.shape} picture as PNG')
    atomic_write_bytes(path, encoded.tobytes())


# --- command line -------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='tvf-evaluate', description=__doc__.split('\n')[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--policy', choices=POLICY_NAMES, required=True)
    parser.add_argument('--k', type=int, default=None,
                        help='place proposals per node (only with --policy tvf)')
    parser.add_argument('--depth', type=int, default=None,
                        help='tree depth (only with --policy tvf)')
    parser.add_argument('--gctn', type=Path, default=DEFAULT_GCTN, help='GCTN checkpoint')
    parser.add_argument('--vf', type=Path, default=DEFAULT_VF, help='foresight checkpoint')
    parser.add_argument('--tasks', nargs='+', default=['all'],
                        help="task names, spec files, or 'train' / 'unseen' / 'all'")
    parser.add_argument('--episodes', type=int, default=20, help='test episodes per task')
    parser.add_argument('--seed', type=int, default=0, help='base seed of the test seeds')
    parser.add_argument('--output', type=Path, required=True, help='results folder')
    parser.add_argument('--pictures', action='store_true',
                        help='write one PNG per episode into OUTPUT/pictures')
    parser.add_argument('--execution', choices=EXECUTIONS, default='carry',
                        help="how actions run: 'carry' moves the block rigidly, 'arm' runs "
                             "the executor's motions on the simulated Panda")
    parser.add_argument('--refine-rotation', action=argparse.BooleanOptionalAction,
                        default=REFINE_ROTATION,
                        help="place at the sub-bin peak of GCTN's rotation values (the "
                             'default); --no-refine-rotation places at the bin centre, as the '
                             'paper does (proposals.rotation_offset)')
    parser.add_argument('--align-to-goal', action=argparse.BooleanOptionalAction,
                        default=ALIGN_TO_GOAL,
                        help='align each action to the blocks the maps show (the default); '
                             "--no-align-to-goal keeps GCTN's pixel centres and rotation, as "
                             'the paper does (search.goal_alignment)')
    add_sensor_model_arguments(parser)
    return parser


def _check_arguments(args) -> None:
    if args.episodes < 1 or args.seed < 0:
        raise ValueError(f'--episodes must be >= 1 and --seed >= 0, got {args.episodes} and '
                         f'{args.seed}')
    if args.policy == 'tvf':
        if args.k is None or args.depth is None:
            raise ValueError('--policy tvf needs --k and --depth')
    elif args.k is not None or args.depth is not None:
        fixed = f' ({args.policy} is K, depth = {TVF_VARIANTS[args.policy]})' \
            if args.policy in TVF_VARIANTS else ''
        raise ValueError(f'--k and --depth go only with --policy tvf{fixed}')
    check_output_dir(args.output, '--output')
    for name in ('results.json', 'results.md'):
        check_output_file(args.output / name, '--output')
    if args.pictures:
        check_output_dir(args.output / 'pictures', '--output pictures')


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        _check_arguments(args)
        specs = resolve_tasks(args.tasks)
        sensor_model = sensor_model_from_arguments(args)
    except ValueError as error:
        return refuse(error)
    for path in remove_stale_temp_files(args.output, recursive=True):
        print(f'removed {path}, left by a run that was killed', file=sys.stderr)
    with SimWorld(with_robot=args.execution == 'arm', sensor_model=sensor_model) as world:
        try:
            policy = load_sim_policy(args.policy, world, gctn_path=args.gctn, vf_path=args.vf,
                                     k=args.k, depth=args.depth,
                                     refine_rotation=args.refine_rotation,
                                     align_to_goal=args.align_to_goal)
        except (FileNotFoundError, ValueError) as error:
            return refuse(' '.join(str(error).split()))
        pictures = args.output / 'pictures' if args.pictures else None
        with tqdm(total=args.episodes * len(specs), unit='episode', desc=args.policy,
                  file=sys.stderr) as progress:
            results = evaluate_policy(policy, specs, args.episodes, world, base_seed=args.seed,
                                      pictures_dir=pictures, progress=progress,
                                      execution=args.execution)
    results['sensor_model'] = args.sensor_model
    results['sensor_seed'] = args.sensor_seed
    results['refine_rotation'] = bool(args.refine_rotation)
    results['align_to_goal'] = bool(args.align_to_goal)
    results['checkpoints'] = {'gctn': str(args.gctn) if args.policy != 'oracle' else None,
                              'vf': str(args.vf) if args.policy.startswith('tvf') else None}
    json_path, md_path = write_results(args.output, {args.policy: results})
    print(results_markdown({args.policy: results}), end='')
    print(f'wrote {json_path} and {md_path}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
