"""Fuzz tasks.load_task_spec: the packaged specs with mutated fields, duplicated keys and
mutated text. Property: ValueError (one line, naming the file) or a TaskSpec that fits the
workspace (height, scatter area) and is named after its file."""

import numpy as np
import yaml

from tests.fuzz.conftest import mutate_tree, read_or_refused
from tvf_perception.config_files import package_config_dir
from tvf_perception.workspace import BLOCK_SIZE_M
from tvf_sim_bridge.tasks import load_task_spec, max_scatter_blocks, task_names, TILE_SIZE_M


# Characters that mean something to YAML.
_SPECIAL = ':-[]{}"\'\t\n&*!|>#%@`,?'


def _mutated_text(text: str, rng) -> str:
    action = rng.integers(4)
    lines = text.splitlines(keepends=True)
    if action == 0 and lines:
        line = lines[int(rng.integers(len(lines)))]
        return text + line  # a key (or list item) repeated
    chars = list(text)
    for _ in range(int(rng.integers(1, 6))):
        at = int(rng.integers(len(chars) + 1))
        if action == 1 and chars:
            chars.pop(min(at, len(chars) - 1))
        else:
            chars.insert(at, _SPECIAL[int(rng.integers(len(_SPECIAL)))])
    return ''.join(chars)


def _tall_or_crowded(rng):
    count = int(rng.integers(1, 40))
    layered = rng.random() < 0.5
    targets = [[0.0, 0.0, k] if layered else [0.0, 0.05 * (k % 2), k // 2]
               for k in range(count)]
    return {'split': 'train', 'stand': '1' if layered else '2', 'targets': targets}


def test_load_task_spec_fuzz(tmp_path, workspace, run_cases):
    folder = package_config_dir('tvf_sim_bridge', 'tasks')
    sources = {name: yaml.safe_load((folder / f'{name}.yaml').read_text())
               for name in task_names()}
    names = sorted(sources)
    limit = max_scatter_blocks(workspace)
    height = workspace.z_max - workspace.z_min
    outcomes = {'refused': 0, 'loaded': 0}

    def case(rng, index):
        name = names[int(rng.integers(len(names)))]
        kind = rng.random()
        if kind < 0.2:
            data = {'name': f'fuzz{index}', **_tall_or_crowded(rng)}
        else:
            data = dict(sources[name], name=f'fuzz{index}')
            for _ in range(int(rng.integers(0 if kind < 0.3 else 1, 4))):
                data = mutate_tree(data, rng)
        try:
            text = yaml.safe_dump(data, sort_keys=False)
        except yaml.YAMLError:
            text = 'name: [\n'
        if kind > 0.75:
            text = _mutated_text(text, rng)
        path = tmp_path / f'fuzz{index}.yaml'
        path.write_text(text)
        spec = read_or_refused(lambda file: load_task_spec(file, workspace), path, ValueError,
                               outcomes)
        if spec is None:
            return
        outcomes['loaded'] += 1
        assert spec.name == path.stem and 1 <= spec.num_blocks <= limit
        top = max(target.layer for target in spec.targets)
        assert TILE_SIZE_M[2] + (top + 1) * BLOCK_SIZE_M <= height + 1e-6
        for target in spec.targets:
            assert np.isfinite([target.x, target.y]).all() and type(target.layer) is int

    seconds = run_cases(33, case)
    assert outcomes['refused'] > 200 and outcomes['loaded'] > 20, outcomes
    print(f'load_task_spec fuzz: {outcomes} in {seconds:.1f} s')
