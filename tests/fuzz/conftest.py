"""Seeded generators of hostile values for the fuzz suite (no hypothesis: a numpy Generator
per target, so every failure reproduces from its case number).

Each target draws CASES inputs; the property is always "the documented error type with a
single-line message naming the input, or a result that passes the format's checks".
"""

import copy
from pathlib import Path
import time
from typing import Any, Callable, Dict, List, Optional, Type

import numpy as np
import pytest

CASES = 500

# Values a careless or hostile writer puts where a number, string, list or dict belongs.
HOSTILE = [
    float('nan'), float('inf'), -float('inf'), 1e30, -1e30, 1e308, -1.0, -1e-7, 0.0, -0.0,
    0, 1, -1, 2 ** 31, 2 ** 63, -(2 ** 63), 10 ** 30, True, False, None, '', 'false', 'true',
    '0', 'nan', 'x' * 300, '../../etc/passwd', [], [1], [1, 2], [1, 2, 3], [[1, 2, 3]],
    {}, {'a': 1}, [None, None, None], ['1', '2', '3'], [float('nan')] * 3, 0.5, 0.28, 3,
]


def hostile_value(rng: np.random.Generator) -> Any:
    return copy.deepcopy(HOSTILE[int(rng.integers(len(HOSTILE)))])


def tree_paths(value, prefix=()) -> List[tuple]:
    """Every path (tuple of keys / indices) into a JSON-like tree, the root included."""
    paths = [prefix]
    if isinstance(value, dict):
        for key, item in value.items():
            paths.extend(tree_paths(item, prefix + (key,)))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            paths.extend(tree_paths(item, prefix + (index,)))
    return paths


def mutate_tree(tree, rng: np.random.Generator):
    """`tree` (a deep copy) with one random change: a value replaced, a key removed or
    added, a list shortened or grown; or a new root."""
    tree = copy.deepcopy(tree)
    paths = tree_paths(tree)
    path = paths[int(rng.integers(len(paths)))]
    if not path:
        return hostile_value(rng) if rng.random() < 0.5 else tree
    parent = tree
    for key in path[:-1]:
        parent = parent[key]
    key = path[-1]
    action = rng.integers(4)
    if action == 0 or not isinstance(parent, (dict, list)):
        parent[key] = hostile_value(rng)
    elif action == 1:
        del parent[key]
    elif action == 2 and isinstance(parent, dict):
        parent[f'extra_{int(rng.integers(100))}'] = hostile_value(rng)
    elif isinstance(parent, list):
        parent.append(copy.deepcopy(parent[key]))
    else:
        parent[key] = hostile_value(rng)
    return tree


def mutate_bytes(data: bytes, rng: np.random.Generator) -> bytes:
    """Bit flips, a truncation, inserted or deleted bytes, or all random bytes."""
    action = rng.integers(5)
    buffer = bytearray(data)
    if action == 0 and buffer:
        for _ in range(int(rng.integers(1, 9))):
            buffer[int(rng.integers(len(buffer)))] ^= 1 << int(rng.integers(8))
        return bytes(buffer)
    if action == 1:
        return bytes(buffer[:int(rng.integers(len(buffer) + 1))])
    if action == 2:
        at = int(rng.integers(len(buffer) + 1))
        return bytes(buffer[:at]) + rng.bytes(int(rng.integers(1, 64))) + bytes(buffer[at:])
    if action == 3 and buffer:
        at = int(rng.integers(len(buffer)))
        return bytes(buffer[:at]) + bytes(buffer[at + int(rng.integers(1, 64)):])
    return rng.bytes(int(rng.integers(0, 2048)))


def single_line_naming(error: BaseException, name: str) -> None:
    text = str(error)
    assert '\n' not in text, f'multi-line error: {text!r}'
    assert name in text, f'error does not name {name}: {text!r}'


def read_or_refused(read: Callable[[Path], Any], path: Path, refusal: Type[BaseException],
                    outcomes: Dict[str, int]) -> Optional[Any]:
    """read(path); or None when it raised `refusal`, after checking that the error is one
    line naming `path` and counting it in outcomes['refused']."""
    try:
        return read(path)
    except refusal as error:
        single_line_naming(error, str(path))
        outcomes['refused'] += 1
        return None


@pytest.fixture
def run_cases():
    """run_cases(seed, case) calls case(rng, index) CASES times, each with its own
    generator default_rng([seed, index]), and returns the seconds taken. A failed property
    or any exception that escapes names the case, which reruns alone from its generator."""
    def run(seed: int, case: Callable[[np.random.Generator, int], None]) -> float:
        started = time.perf_counter()
        for index in range(CASES):
            try:
                case(np.random.default_rng([seed, index]), index)
            except Exception as error:  # the property: nothing else escapes
                raise AssertionError(f'fuzz case {index} (seed {seed}): '
                                     f'{type(error).__name__}: {error}') from error
        return time.perf_counter() - started
    return run
