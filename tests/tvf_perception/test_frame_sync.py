"""Approximate time synchronisation (ROS-free core of the perception node)."""

import numpy as np
import pytest

from tvf_perception.frame_sync import FrameSync, StampedHistory

MS = 1_000_000


def test_a_set_is_emitted_by_the_item_that_completes_it():
    sync = FrameSync(['a', 'b', 'c'], tolerance_ns=50 * MS)
    assert sync.push('a', 100 * MS, 'a1') is None
    assert sync.push('b', 110 * MS, 'b1') is None
    synced = sync.push('c', 130 * MS, 'c1')
    assert synced is not None
    assert dict(synced.items) == {'a': 'a1', 'b': 'b1', 'c': 'c1'}
    assert synced.stamp_ns == 100 * MS  # the oldest stamp of the set
    assert synced.spread_ns == 30 * MS
    assert all(sync.buffered(stream) == 0 for stream in 'abc')


def test_stamps_further_apart_than_the_tolerance_never_make_a_set():
    sync = FrameSync(['a', 'b'], tolerance_ns=50 * MS)
    assert sync.push('a', 0, 'a0') is None
    assert sync.push('b', 51 * MS, 'b0') is None
    # The next capture of `a` matches the waiting `b`.
    synced = sync.push('a', 60 * MS, 'a1')
    assert dict(synced.items) == {'a': 'a1', 'b': 'b0'}
    # a0 was older than the set: dropped, never emitted later.
    assert sync.buffered('a') == 0
    assert sync.push('b', 10 * MS, 'late') is None  # older than the last set of `b`


def test_the_nearest_candidate_of_each_stream_is_taken():
    sync = FrameSync(['a', 'b'], tolerance_ns=50 * MS)
    sync.push('a', 0, 'a0')
    sync.push('a', 40 * MS, 'a40')
    sync.push('a', 90 * MS, 'a90')
    synced = sync.push('b', 45 * MS, 'b45')
    assert dict(synced.items) == {'a': 'a40', 'b': 'b45'}
    # a90 is newer than the set and waits for the next capture of b.
    assert sync.buffered('a') == 1
    assert dict(sync.push('b', 95 * MS, 'b95').items) == {'a': 'a90', 'b': 'b95'}


def test_reordered_arrivals_and_a_full_queue():
    sync = FrameSync(['a', 'b'], tolerance_ns=5 * MS, queue_size=3)
    for stamp in (30, 10, 20):
        sync.push('a', stamp * MS, f'a{stamp}')
    assert sync.buffered('a') == 3
    sync.push('a', 40 * MS, 'a40')  # drops the oldest (a10)
    assert sync.push('a', 5 * MS, 'a5') is None  # older than a full queue holds
    assert sync.buffered('a') == 3
    assert sync.push('b', 11 * MS, 'b11') is None  # a10 fell off: nothing near 11 ms
    assert dict(sync.push('b', 21 * MS, 'b21').items) == {'a': 'a20', 'b': 'b21'}


def test_regular_captures_with_jitter_give_one_set_each():
    rng = np.random.default_rng(0)
    streams = [(camera, kind) for camera in ('front', 'left', 'right')
               for kind in ('color', 'depth')]
    tolerance = 50 * MS
    sync = FrameSync(streams, tolerance_ns=tolerance)
    sets = []
    for capture in range(40):
        base = capture * 500 * MS
        arrivals = [(stream, base + int(rng.integers(0, tolerance // 2))) for stream in streams]
        for index in rng.permutation(len(arrivals)):  # any arrival order
            stream, stamp = arrivals[index]
            synced = sync.push(stream, stamp, (capture, stream))
            if synced is not None:
                sets.append(synced)
    assert len(sets) == 40
    for capture, synced in enumerate(sets):
        assert synced.spread_ns <= tolerance
        assert {item[0] for item in synced.items.values()} == {capture}
        assert set(synced.items) == set(streams)
    assert all(a.stamp_ns < b.stamp_ns for a, b in zip(sets, sets[1:]))


def test_a_dropped_message_loses_only_its_own_set():
    sync = FrameSync(['color', 'depth'], tolerance_ns=10 * MS)
    sets = []
    for capture in range(5):
        stamp = capture * 100 * MS
        sets.append(sync.push('color', stamp, capture))
        if capture != 2:  # the depth image of capture 2 is lost
            sets.append(sync.push('depth', stamp + MS, capture))
    emitted = [s.items['color'] for s in sets if s is not None]
    assert emitted == [0, 1, 3, 4]


def test_clear_forgets_everything():
    sync = FrameSync(['a', 'b'], tolerance_ns=0)
    sync.push('a', 5, 'x')
    sync.push('b', 5, 'y')
    sync.push('a', 9, 'z')
    sync.clear()
    assert sync.buffered('a') == 0
    assert sync.push('a', 1, 'old') is None and sync.buffered('a') == 1  # not stale anymore


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match='distinct'):
        FrameSync(['a', 'a'], tolerance_ns=1)
    with pytest.raises(ValueError, match='distinct'):
        FrameSync([], tolerance_ns=1)
    with pytest.raises(ValueError, match='tolerance_ns'):
        FrameSync(['a'], tolerance_ns=-1)
    with pytest.raises(ValueError, match='tolerance_ns'):
        FrameSync(['a'], tolerance_ns=0.05)
    with pytest.raises(ValueError, match='queue_size'):
        FrameSync(['a'], tolerance_ns=1, queue_size=0)
    sync = FrameSync(['a'], tolerance_ns=1)
    with pytest.raises(ValueError, match='unknown stream'):
        sync.push('b', 0, None)
    with pytest.raises(ValueError, match='integer nanoseconds'):
        sync.push('a', 1.5, None)
    with pytest.raises(ValueError, match='capacity'):
        StampedHistory(0)


def test_stamped_history_gives_the_nearest_item_within_the_tolerance():
    history = StampedHistory(capacity=3)
    for stamp in (0, 10, 20, 30):
        history.add(stamp * MS, f'p{stamp}')
    assert len(history) == 3  # p0 fell out
    assert history.nearest(12 * MS, 5 * MS) == 'p10'
    assert history.nearest(26 * MS, 5 * MS) == 'p30'
    assert history.nearest(25 * MS, 5 * MS) == 'p30'  # a tie goes to the later pose
    assert history.nearest(1 * MS, 5 * MS) is None  # p0 is gone, p10 too far
    assert history.nearest(40 * MS, 5 * MS) is None
    assert StampedHistory().nearest(0, 10) is None
