"""tvf_perception.temporal_filter: the per-pixel median over frames of a static scene, which
ignores flying pixels and dropouts, and the test for a scene that moved."""

import numpy as np
import pytest

from tvf_perception.temporal_filter import (load_temporal_filter, TemporalDepthFilter,
                                            TemporalFilterConfig)

RANGE = (0.01, 10.0)
SHAPE = (120, 160)


def frame(rng, depth_m, sigma_m):
    color = np.full(SHAPE + (3,), 100, dtype=np.uint8)
    return color, (depth_m + rng.normal(0.0, sigma_m, SHAPE)).astype(np.float32)


@pytest.mark.parametrize('frames, high', [(4, 0.6), (8, 0.45), (16, 0.33)])
def test_noise_of_a_static_scene_drops_with_the_frames(frames, high):
    rng = np.random.default_rng(0)
    temporal = TemporalDepthFilter(TemporalFilterConfig(frames=frames))
    for _ in range(frames):
        temporal.add(*frame(rng, 1.0, 0.004), RANGE)
    _, depth = temporal.result()
    # The median of N normal samples: about 1.25 / sqrt(N) of one sample's spread.
    assert 0.9 / np.sqrt(frames) < np.std(depth - 1.0) / 0.004 < high
    assert abs(np.mean(depth - 1.0)) < 2e-4
    assert temporal.frames_held == frames


def test_flying_pixels_and_dropouts_at_an_edge_are_ignored():
    temporal = TemporalDepthFilter(TemporalFilterConfig(frames=8))
    rng = np.random.default_rng(1)
    table, block = np.float32(1.0), np.float32(0.96)
    for index in range(8):
        color, depth = frame(rng, 1.0, 0.0)
        depth[:, :80] = block
        # The edge column reads the table, a flying depth between, or no data.
        depth[:, 80] = [table, 0.97, table, np.nan, table, 0.985, table, np.nan][index]
        temporal.add(color, depth, RANGE)
    _, out = temporal.result()
    assert np.all(out[:, 80] == table)
    assert np.all(out[:, :80] == block) and np.all(out[:, 81:] == table)


def test_a_pixel_needs_valid_depth_in_enough_frames():
    temporal = TemporalDepthFilter(TemporalFilterConfig(frames=8, min_valid_fraction=0.25))
    for index in range(8):
        color, depth = frame(np.random.default_rng(index), 1.0, 0.0)
        if index != 0:
            depth[0, 0] = np.nan  # valid in one frame of eight: no data
        if index not in (2, 5):
            depth[0, 1] = 0.0  # valid in two frames: their median
        temporal.add(color, depth, RANGE)
    _, out = temporal.result()
    assert np.isnan(out[0, 0]) and out[0, 1] == np.float32(1.0)


def test_the_colour_is_the_mean_of_the_frames_and_inputs_are_untouched():
    temporal = TemporalDepthFilter(TemporalFilterConfig(frames=4))
    for value in (90, 100, 110, 120):
        color = np.full(SHAPE + (3,), value, dtype=np.uint8)
        depth = np.ones(SHAPE, dtype=np.float32)
        kept = depth.copy()
        temporal.add(color, depth, RANGE)
        assert np.array_equal(depth, kept)
    color, _ = temporal.result()
    assert np.all(color == 105)


def test_the_window_slides_and_a_reset_forgets_it():
    rng = np.random.default_rng(3)
    temporal = TemporalDepthFilter(TemporalFilterConfig(frames=4))
    for _ in range(4):
        temporal.add(*frame(rng, 1.0, 0.0), RANGE)
    for _ in range(4):
        temporal.add(*frame(rng, 0.9, 0.0), RANGE)
    assert np.all(temporal.result()[1] == np.float32(0.9))
    temporal.reset()
    assert temporal.frames_held == 0
    with pytest.raises(ValueError, match='no frame'):
        temporal.result()
    color, depth = frame(rng, 0.8, 0.001)
    _, out = temporal.update(color, depth, RANGE)
    assert np.array_equal(out, depth) and temporal.frames_held == 1


def test_a_moved_scene_is_told_from_noise_and_flying_pixels():
    rng = np.random.default_rng(4)
    temporal = TemporalDepthFilter(TemporalFilterConfig(frames=8))
    assert not temporal.moved(frame(rng, 1.0, 0.0)[1], RANGE)  # nothing held yet
    temporal.add(*frame(rng, 1.0, 0.005), RANGE)
    _, noisy = frame(rng, 1.0, 0.005)
    noisy[::10, ::10] = 0.97  # 1 % flying pixels
    assert not temporal.moved(noisy, RANGE)
    _, arm = frame(rng, 1.0, 0.005)
    arm[:30, :40] = 0.6  # the arm over 6 % of the image
    assert temporal.moved(arm, RANGE)
    assert not temporal.moved(np.full(SHAPE, np.nan, dtype=np.float32), RANGE)
    assert not temporal.moved(np.ones((10, 10), dtype=np.float32), RANGE)


def test_config_is_checked_and_read_from_the_perception_config(tmp_path):
    for bad in (dict(frames=0), dict(frames=True), dict(frames=65), dict(motion_m=0.0),
                dict(min_valid_fraction=1.5), dict(motion_fraction=float('nan'))):
        with pytest.raises(ValueError):
            TemporalFilterConfig(**bad)
    with pytest.raises(ValueError, match='colour'):
        TemporalDepthFilter().add(np.zeros((4, 4), np.uint8), np.zeros((4, 4), np.float32),
                                  RANGE)
    assert load_temporal_filter().frames >= 1
    path = tmp_path / 'perception.yaml'
    path.write_text('background_filter: {min_height_m: 0.0025, min_value: 0}\n')
    assert load_temporal_filter(path) == TemporalFilterConfig(frames=1)
    path.write_text('temporal_filter: {frames: 4, motion_m: 0.03}\n')
    assert load_temporal_filter(path) == TemporalFilterConfig(frames=4, motion_m=0.03)
    path.write_text('temporal_filter: {frames: 4, other: 1}\n')
    with pytest.raises(ValueError, match='temporal_filter takes'):
        load_temporal_filter(path)
