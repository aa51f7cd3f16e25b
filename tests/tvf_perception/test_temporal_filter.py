"""tvf_perception.temporal_filter: the mean over frames of a static scene, restarted on motion."""

import numpy as np
import pytest

from tvf_perception.temporal_filter import (load_temporal_filter, TemporalDepthFilter,
                                            TemporalFilterConfig)

RANGE = (0.01, 10.0)
SHAPE = (120, 160)


def frame(rng, depth_m, sigma_m):
    color = np.full(SHAPE + (3,), 100, dtype=np.uint8)
    return color, (depth_m + rng.normal(0.0, sigma_m, SHAPE)).astype(np.float32)


@pytest.mark.parametrize('frames', [4, 8])
def test_noise_of_a_static_scene_drops_with_the_square_root_of_the_frames(frames):
    rng = np.random.default_rng(0)
    temporal = TemporalDepthFilter(TemporalFilterConfig(frames=frames))
    for _ in range(frames):
        _, depth = temporal.update(*frame(rng, 1.0, 0.004), RANGE)
    assert np.std(depth - 1.0) == pytest.approx(0.004 / np.sqrt(frames), rel=0.1)
    assert abs(np.mean(depth - 1.0)) < 1e-4


def test_a_pixel_that_moves_restarts_at_once():
    rng = np.random.default_rng(1)
    temporal = TemporalDepthFilter(TemporalFilterConfig(frames=8, reset_m=0.025))
    for _ in range(8):
        temporal.update(*frame(rng, 1.0, 0.002), RANGE)
    color, depth = frame(rng, 1.0, 0.0)
    depth[:10] = 0.96  # a block arrived
    color[:10] = 200
    out_color, out_depth = temporal.update(color, depth, RANGE)
    assert np.array_equal(out_depth[:10], depth[:10]) and np.all(out_color[:10] == 200)
    assert np.all(np.abs(out_depth[10:] - 1.0) < 0.01)


def test_dropouts_are_bridged_for_a_while_then_read_no_data():
    rng = np.random.default_rng(2)
    temporal = TemporalDepthFilter(TemporalFilterConfig(frames=3))
    temporal.update(*frame(rng, 1.0, 0.0), RANGE)
    color, depth = frame(rng, 1.0, 0.0)
    depth[0, 0] = np.nan
    for step in range(3):
        _, out = temporal.update(color, depth, RANGE)
        assert np.isnan(out[0, 0]) == (step == 2)
    assert np.all(out[1:] == np.float32(1.0))


def test_config_is_checked_and_read_from_the_perception_config(tmp_path):
    for bad in (dict(frames=0), dict(frames=True), dict(reset_m=0.0)):
        with pytest.raises(ValueError):
            TemporalFilterConfig(**bad)
    assert load_temporal_filter().frames >= 1
    path = tmp_path / 'perception.yaml'
    path.write_text('background_filter: {min_height_m: 0.0025, min_value: 0}\n')
    assert load_temporal_filter(path) == TemporalFilterConfig(frames=1)
    path.write_text('temporal_filter: {frames: 4, other: 1}\n')
    with pytest.raises(ValueError, match='temporal_filter takes'):
        load_temporal_filter(path)
