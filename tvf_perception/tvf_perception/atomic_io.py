"""Atomic file writes: write a temporary file beside the target, then rename it over.

A reader therefore sees either the old file or the whole new one, never a partial file,
even if the writer is killed mid-way.
"""

import contextlib
import json
import os
from pathlib import Path
import tempfile
from typing import Any, BinaryIO, Iterator, Union


@contextlib.contextmanager
def atomic_writer(path: Union[str, Path]) -> Iterator[BinaryIO]:
    """Yield a binary file; on a clean exit it replaces `path`, on an error it vanishes."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temp_name = tempfile.mkstemp(dir=path.parent, prefix=f'.{path.name}.', suffix='.tmp')
    try:
        with os.fdopen(handle, 'wb') as stream:
            yield stream
            stream.flush()
            os.fsync(stream.fileno())
        # mkstemp creates the file private (0600); give it the mode a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temp_name, 0o666 & ~umask)
        os.replace(temp_name, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temp_name)
        raise


def atomic_write_bytes(path: Union[str, Path], data: bytes) -> None:
    with atomic_writer(path) as stream:
        stream.write(data)


def atomic_write_json(path: Union[str, Path], value: Any) -> None:
    atomic_write_bytes(path, (json.dumps(value, indent=2, sort_keys=True) + '\n').encode())
