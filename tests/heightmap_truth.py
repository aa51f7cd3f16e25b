"""A fused height map against the simulator's true block poses."""

import pytest

from tvf_sim_bridge.scene import block_tops_in_cell

# Fused heights may differ from the true block tops by this much.
TOLERANCE_M = 0.003


def check_block_tops(height, poses, workspace) -> int:
    """Assert that at each block centre's pixel the height lies between the lowest and the
    highest block top in that cell, and is that top where the cell lies on one top face;
    returns the number of such cells."""
    on_one_face = 0
    for x, y, _, _ in poses:
        row, col = workspace.world_to_pixel(x, y)
        low, high = block_tops_in_cell(poses, workspace, row, col)
        assert low - TOLERANCE_M <= height[row, col] <= high + TOLERANCE_M
        if low == high:
            on_one_face += 1
            assert height[row, col] == pytest.approx(high, abs=TOLERANCE_M)
    return on_one_face
