"""Approximate time synchronisation of several message streams (message_filters is not on
PyPI), and a stamped history for "the pose nearest this stamp". No ROS: stamps are integer
nanoseconds and items are whatever the caller stores.

`FrameSync` buffers the latest `queue_size` items of each stream. When an item arrives it
is the newest candidate of a set: for every other stream the buffered item whose stamp is
nearest to it is taken, and the set is emitted when all the stamps of the set lie within
`tolerance_ns` of each other (max - min <= tolerance). Emitting a set drops, in every
stream, the set's item and everything older, so each item goes into at most one set and
sets come out in time order. An item older than the last set emitted from its stream is
stale and dropped at once.
"""

from collections import deque
from dataclasses import dataclass
from typing import Any, Deque, Dict, Hashable, Mapping, Optional, Sequence, Tuple

# Stamps everywhere in the project are integer nanoseconds (this is their one conversion
# factor; ros_interfaces.stamp_to_ns reads a builtin_interfaces/Time into one).
NS_PER_S = 1_000_000_000


def _check_stamp(stamp_ns) -> int:
    if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, int):
        raise ValueError(f'stamps must be integer nanoseconds, got {stamp_ns!r}')
    return stamp_ns


@dataclass(frozen=True)
class SyncedSet:
    """One item per stream, all stamped within the tolerance. `stamp_ns` is the oldest
    stamp of the set: every item was captured at or after it."""

    items: Mapping[Hashable, Any]
    stamps_ns: Mapping[Hashable, int]

    @property
    def stamp_ns(self) -> int:
        return min(self.stamps_ns.values())

    @property
    def spread_ns(self) -> int:
        return max(self.stamps_ns.values()) - min(self.stamps_ns.values())


class FrameSync:
    """Approximate-time synchroniser of `streams`; see the module docstring."""

    def __init__(self, streams: Sequence[Hashable], tolerance_ns: int, queue_size: int = 8):
        streams = tuple(streams)
        if not streams or len(set(streams)) != len(streams):
            raise ValueError(f'FrameSync needs distinct stream names, got {list(streams)}')
        if isinstance(tolerance_ns, bool) or not isinstance(tolerance_ns, int) \
                or tolerance_ns < 0:
            raise ValueError(f'tolerance_ns must be an integer >= 0, got {tolerance_ns!r}')
        if isinstance(queue_size, bool) or not isinstance(queue_size, int) or queue_size < 1:
            raise ValueError(f'queue_size must be an integer >= 1, got {queue_size!r}')
        self.streams = streams
        self.tolerance_ns = tolerance_ns
        self._queues: Dict[Hashable, Deque[Tuple[int, Any]]] = {
            stream: deque(maxlen=queue_size) for stream in streams}
        self._emitted_ns: Dict[Hashable, Optional[int]] = dict.fromkeys(streams)

    def clear(self) -> None:
        """Forget every buffered item (the stale-item memory too)."""
        for queue in self._queues.values():
            queue.clear()
        self._emitted_ns = dict.fromkeys(self.streams)

    def buffered(self, stream: Hashable) -> int:
        return len(self._queues[self._check_stream(stream)])

    def _check_stream(self, stream: Hashable) -> Hashable:
        if stream not in self._queues:
            raise ValueError(f'unknown stream {stream!r}; streams are {list(self.streams)}')
        return stream

    def push(self, stream: Hashable, stamp_ns: int, item: Any) -> Optional[SyncedSet]:
        """Add one item; returns the set it completes, or None."""
        queue = self._queues[self._check_stream(stream)]
        stamp_ns = _check_stamp(stamp_ns)
        emitted = self._emitted_ns[stream]
        if emitted is not None and stamp_ns <= emitted:
            return None
        new_entry = (stamp_ns, item)
        # Keep each queue in stamp order even if a transport reorders messages (a stable
        # sort: of equal stamps the later arrival stays behind).
        entries = sorted([*queue, new_entry], key=lambda entry: entry[0])
        queue.clear()
        queue.extend(entries)  # a full queue drops its oldest entries
        if not any(entry is new_entry for entry in queue):
            return None  # older than everything a full queue holds
        chosen = {stream: new_entry}
        for other in self.streams:
            if other == stream:
                continue
            candidates = self._queues[other]
            if not candidates:
                return None
            chosen[other] = min(candidates, key=lambda entry: abs(entry[0] - stamp_ns))
        stamps = {name: entry[0] for name, entry in chosen.items()}
        if max(stamps.values()) - min(stamps.values()) > self.tolerance_ns:
            return None
        for name, stamp in stamps.items():
            kept = [entry for entry in self._queues[name] if entry[0] > stamp]
            self._queues[name].clear()
            self._queues[name].extend(kept)
            self._emitted_ns[name] = stamp
        return SyncedSet(items={name: entry[1] for name, entry in chosen.items()},
                         stamps_ns=stamps)


class StampedHistory:
    """The latest `capacity` stamped items of one stream (e.g. hand poses) and the one
    nearest a given stamp."""

    def __init__(self, capacity: int = 256):
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise ValueError(f'capacity must be an integer >= 1, got {capacity!r}')
        self._entries: Deque[Tuple[int, Any]] = deque(maxlen=capacity)

    def __len__(self) -> int:
        return len(self._entries)

    def add(self, stamp_ns: int, item: Any) -> None:
        self._entries.append((_check_stamp(stamp_ns), item))

    def nearest(self, stamp_ns: int, tolerance_ns: int) -> Optional[Any]:
        """The item whose stamp is nearest `stamp_ns` if within `tolerance_ns`, else None
        (ties go to the later item)."""
        stamp_ns = _check_stamp(stamp_ns)
        best, best_gap = None, None
        for stamp, item in self._entries:
            gap = abs(stamp - stamp_ns)
            if gap <= tolerance_ns and (best_gap is None or gap <= best_gap):
                best, best_gap = item, gap
        return best
