"""Pick-and-place motion time under the real-robot and the simulator executor settings.

    .venv/bin/python bench/bench_pick_place_time.py [--commands 12] [--seed 0]
        [--output bench/results/pick_place_time.json]

For each arm (fr3, panda) and each parameter file (tvf_executor config/params/executor.yaml: the
real-robot defaults; config/params/executor_sim.yaml: the simulator's), plans the same random
pick-and-place commands from the home pose with the executor's own planner (plan_command)
and reports the motion duration of a whole command (home, pick, place, home) and of each
phase, and the peak suction-tip speed per phase. This is planned motion time: the time a
controller that tracks the trajectories needs, without the suction and grasp waits (about
0.1 s to 0.5 s per command on a real cup) or the executor's settling checks.
"""

import argparse
from pathlib import Path
import sys
import time

import numpy as np

from tvf_executor.execution import command_from_poses, CommandRejected, plan_command
from tvf_executor.kinematics import PandaKinematics
from tvf_executor.parameter_files import (executor_config, executor_parameters,
                                          REAL_PARAMETER_FILE, SIM_PARAMETER_FILE)
from tvf_executor.robot import load_robot_description, ROBOTS
from tvf_executor.trajectory import tip_speeds
from tvf_perception.atomic_io import atomic_write_bytes, atomic_write_json
from tvf_perception.workspace import load_workspace

BLOCK_TOP_HEIGHTS_M = (0.04, 0.085, 0.125)  # one, two and three blocks high


def random_commands(count: int, seed: int, workspace):
    """(pick xyz, place xyz, place yaw) inside the workspace, 3 cm in from its edges."""
    rng = np.random.default_rng(seed)
    margin = 0.03
    commands = []
    for _ in range(count):
        pick, place = (np.array([rng.uniform(workspace.x_min + margin, workspace.x_max - margin),
                                 rng.uniform(workspace.y_min + margin, workspace.y_max - margin),
                                 rng.choice(BLOCK_TOP_HEIGHTS_M)]) for _ in range(2))
        commands.append((pick, place, float(rng.uniform(-np.pi, np.pi))))
    return commands


def measure(robot: str, file_name: str, commands, workspace) -> dict:
    parameters = executor_parameters(file_name)
    config = executor_config(parameters)
    description = load_robot_description(robot=robot)
    durations, phase_times, phase_peaks, rejected = [], {}, {}, []
    with PandaKinematics(description) as kinematics:
        for pick, place, yaw in commands:
            command = command_from_poses(
                [pick, place], [[0, 0, 0, 1], [0, 0, np.sin(yaw / 2), np.cos(yaw / 2)]], '',
                workspace, config.max_tilt_rad)
            try:
                plan = plan_command(command, description.home_joint_positions, kinematics,
                                    workspace, config)
            except CommandRejected as error:
                rejected.append(str(error))
                continue
            durations.append(plan.duration)
            for phase in plan.phases:
                phase_times.setdefault(phase.name, []).append(phase.samples.duration)
                phase_peaks.setdefault(phase.name, []).append(
                    float(np.max(tip_speeds(kinematics, phase.samples))))
    return {
        'robot': robot, 'parameter_file': file_name,
        'settings': {name: getattr(config, name) for name in (
            'safety_factor', 'max_tip_speed_m_s', 'final_approach_distance_m',
            'final_approach_speed_m_s')},
        'commands_planned': len(durations), 'commands_rejected': len(rejected),
        'rejections': rejected,
        'command_duration_s': {'mean': float(np.mean(durations)),
                               'min': float(np.min(durations)),
                               'max': float(np.max(durations))},
        'phase_duration_mean_s': {k: float(np.mean(v)) for k, v in phase_times.items()},
        'phase_peak_tip_speed_m_s': {k: float(np.max(v)) for k, v in phase_peaks.items()},
    }


def markdown(report: dict) -> str:
    lines = ['# Pick-and-place motion time', '',
             f'{report["commands"]} random commands (seed {report["seed"]}), from home back '
             'to home; planned motion only (bench/bench_pick_place_time.py).', '',
             '| robot | parameters | mean s | min s | max s | peak tip m/s | descent s |',
             '|---|---|---|---|---|---|---|']
    for row in report['runs']:
        duration = row['command_duration_s']
        peak = max(row['phase_peak_tip_speed_m_s'].values())
        lines.append(f'| {row["robot"]} | {row["parameter_file"]} | {duration["mean"]:.2f} | '
                     f'{duration["min"]:.2f} | {duration["max"]:.2f} | {peak:.3f} | '
                     f'{row["phase_duration_mean_s"]["descend_to_pick"]:.2f} |')
    return '\n'.join(lines) + '\n'


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--commands', type=int, default=12)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--output', type=Path,
                        default=Path('bench/results/pick_place_time.json'))
    args = parser.parse_args(argv)
    workspace = load_workspace()
    commands = random_commands(args.commands, args.seed, workspace)
    started = time.monotonic()
    runs = [measure(robot, file_name, commands, workspace)
            for robot in ROBOTS for file_name in (REAL_PARAMETER_FILE, SIM_PARAMETER_FILE)]
    report = {'commands': args.commands, 'seed': args.seed, 'runs': runs,
              'wall_time_s': time.monotonic() - started}
    atomic_write_json(args.output, report)
    text = markdown(report)
    atomic_write_bytes(args.output.with_suffix('.md'), text.encode())
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
