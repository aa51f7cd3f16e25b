"""No function of the packages or the benchmarks runs over 100 lines (split it where it
reads better in parts)."""

import ast

MAX_FUNCTION_LINES = 100
FOLDERS = ('tvf_perception', 'tvf_executor', 'tvf_planner', 'tvf_sim_bridge', 'bench')


def test_no_function_is_longer_than_100_lines(repo_root):
    long = []
    for folder in FOLDERS:
        for path in (repo_root / folder).rglob('*.py'):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    lines = node.end_lineno - node.lineno + 1
                    if lines > MAX_FUNCTION_LINES:
                        long.append(f'{path.relative_to(repo_root)}:{node.lineno} '
                                    f'{node.name} ({lines} lines)')
    assert not long, long
