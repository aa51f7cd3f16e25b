"""Atomic file writes: write a temporary file beside the target, then rename it over.

A reader therefore sees either the old file or the whole new one, never a partial file,
even if the writer is killed mid-way. The temporary file is `.<target name>.<random>.tmp`
in the target's folder; a killed writer leaves it behind, and `remove_stale_temp_files`
(called by every tool at the start of a run where it writes) deletes the old ones.
"""

import contextlib
import json
import os
from pathlib import Path
import secrets
import time
from typing import Any, BinaryIO, Iterator, List, Optional, Union

TEMP_SUFFIX = '.tmp'
# A temporary file younger than this may belong to a writer at work: it is left alone.
STALE_TEMP_AGE_S = 60.0
_CREATE_TRIES = 100


def temp_file_pattern(target_name: str = '*') -> str:
    """Glob pattern of the temporary files atomic_writer makes for `target_name`."""
    return f'.{target_name}.*{TEMP_SUFFIX}'


def _create_temp(folder: Path, name: str) -> Path:
    """Create a new, empty temporary file for `name` in `folder`. Mode 0666 goes through
    the kernel's umask (and default ACLs) as for a plain open(): the process umask is
    never read or changed, so other threads are unaffected."""
    for _ in range(_CREATE_TRIES):
        temp = folder / f'.{name}.{secrets.token_hex(6)}{TEMP_SUFFIX}'
        try:
            handle = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL
                             | getattr(os, 'O_CLOEXEC', 0), 0o666)
        except FileExistsError:
            continue
        os.close(handle)
        return temp
    raise FileExistsError(f'{folder}: no free temporary file name for {name}')


def _fsync_directory(folder: Path) -> None:
    """Make a rename in `folder` durable (a crash right after it keeps the new file)."""
    handle = os.open(folder, os.O_RDONLY | getattr(os, 'O_DIRECTORY', 0))
    try:
        os.fsync(handle)
    finally:
        os.close(handle)


@contextlib.contextmanager
def atomic_writer(path: Union[str, Path]) -> Iterator[BinaryIO]:
    """Yield a binary file; on a clean exit it replaces `path`, on an error it vanishes."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temp = _create_temp(path.parent, path.name)
    try:
        with open(temp, 'wb') as stream:
            yield stream
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temp)
        raise
    _fsync_directory(path.parent)


def atomic_write_bytes(path: Union[str, Path], data: bytes) -> None:
    with atomic_writer(path) as stream:
        stream.write(data)


def atomic_write_json(path: Union[str, Path], value: Any) -> None:
    atomic_write_bytes(path, (json.dumps(value, indent=2, sort_keys=True) + '\n').encode())


def atomic_write_results(path: Union[str, Path], value: Any, markdown: str) -> Path:
    """A bench's results: `value` as JSON at `path` and `markdown` beside it with .md, each
    written atomically; returns the Markdown's path."""
    markdown_path = Path(path).with_suffix('.md')
    atomic_write_json(path, value)
    atomic_write_bytes(markdown_path, markdown.encode())
    return markdown_path


def remove_stale_temp_files(folder: Union[str, Path], min_age_s: float = STALE_TEMP_AGE_S,
                            now_s: Optional[float] = None, target_name: str = '*',
                            recursive: bool = False) -> List[Path]:
    """Delete the temporary files of killed writers in `folder` (with `recursive`, in its
    subfolders too): those of `target_name` (glob; default any), last modified at least
    `min_age_s` ago. Returns the files removed."""
    folder = Path(folder)
    now_s = time.time() if now_s is None else now_s
    pattern = temp_file_pattern(target_name)
    if not folder.is_dir():
        return []
    found = folder.rglob(pattern) if recursive else folder.glob(pattern)
    removed = []
    for path in sorted(found):
        try:
            if path.is_file() and now_s - path.stat().st_mtime >= min_age_s:
                path.unlink()
                removed.append(path)
        except FileNotFoundError:
            continue  # its writer finished or removed it meanwhile
    return removed


def check_output_file(path: Union[str, Path], what: str = 'output file') -> Path:
    """Refuse (ValueError, one line) an output file path that cannot be written: an
    existing directory, a parent that is a file, or a folder without write permission.
    Creates no file; call it before the long work that ends in the write."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f'{what} {path} is an existing directory, expected a file path')
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f'{what} {path} exists and is not writable')
    _check_writable_folder(path.parent, what, path)
    return path


def check_output_dir(path: Union[str, Path], what: str = 'output folder') -> Path:
    """Refuse (ValueError, one line) an output folder that cannot be written: an existing
    file, or a folder (or its nearest existing parent) without write permission."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f'{what} {path} is an existing file, expected a folder')
    _check_writable_folder(path, what, path)
    return path


def _check_writable_folder(folder: Path, what: str, path: Path) -> None:
    existing = folder
    while not existing.exists():
        if existing.parent == existing:
            break
        existing = existing.parent
    if existing.exists() and not existing.is_dir():
        raise ValueError(f'{what} {path}: {existing} is a file, not a folder')
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ValueError(f'{what} {path}: {existing} is not writable')
