"""atomic_io: the mode of a new file follows the umask without the process umask ever being
changed, the folder is synced after the rename, killed writers' temp files are cleaned,
output paths are checked before work starts."""

import json
import os
import threading

import pytest

from tvf_perception import atomic_io
from tvf_perception.atomic_io import (atomic_write_bytes, atomic_writer, check_output_dir,
                                      check_output_file, remove_stale_temp_files)


def test_mode_follows_the_umask_and_the_umask_is_never_touched(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(os, 'umask', lambda mask: calls.append(mask) or 0o022)
    atomic_write_bytes(tmp_path / 'a.bin', b'data')
    assert calls == []
    monkeypatch.undo()
    old = os.umask(0o027)
    try:
        atomic_write_bytes(tmp_path / 'b.bin', b'data')
    finally:
        os.umask(old)
    assert (tmp_path / 'b.bin').stat().st_mode & 0o777 == 0o640
    assert (tmp_path / 'b.bin').read_bytes() == b'data'


def test_other_threads_files_keep_their_mode_while_writers_run(tmp_path):
    """A file another thread creates during many atomic writes gets the umask's mode."""
    stop = threading.Event()

    def writer():
        while not stop.is_set():
            atomic_write_bytes(tmp_path / 'busy.bin', b'x')

    thread = threading.Thread(target=writer)
    thread.start()
    try:
        modes = set()
        for index in range(200):
            path = tmp_path / f'other{index}'
            with open(path, 'w'):
                pass
            modes.add(path.stat().st_mode & 0o777)
    finally:
        stop.set()
        thread.join()
    umask = os.umask(0)
    os.umask(umask)
    assert modes == {0o666 & ~umask}


def test_the_folder_is_synced_after_the_rename(tmp_path, monkeypatch):
    synced = []
    real = atomic_io._fsync_directory
    monkeypatch.setattr(atomic_io, '_fsync_directory',
                        lambda folder: synced.append((folder, (folder / 'c.bin').exists()))
                        or real(folder))
    atomic_write_bytes(tmp_path / 'c.bin', b'1')
    assert synced == [(tmp_path, True)]


def test_a_failed_write_leaves_neither_file_nor_temp(tmp_path):
    with pytest.raises(RuntimeError):
        with atomic_writer(tmp_path / 'd.bin') as stream:
            stream.write(b'partial')
            raise RuntimeError('killed')
    assert list(tmp_path.iterdir()) == []


def test_stale_temp_files_are_removed_young_ones_and_others_kept(tmp_path):
    nested = tmp_path / 'train' / 'tower'
    nested.mkdir(parents=True)
    old = nested / '.episode_000000.npz.ab12cd.tmp'
    young = nested / '.episode_000002.npz.ef34ab.tmp'
    other = nested / 'notes.tmp'
    for path in (old, young, other):
        path.write_bytes(b'x')
    os.utime(old, (1_000_000, 1_000_000))
    assert remove_stale_temp_files(tmp_path) == []
    assert remove_stale_temp_files(tmp_path, recursive=True) == [old]
    assert young.exists() and other.exists() and not old.exists()


def test_output_paths_are_checked(tmp_path):
    (tmp_path / 'folder').mkdir()
    (tmp_path / 'file').write_text('x')
    with pytest.raises(ValueError, match='is an existing directory'):
        check_output_file(tmp_path / 'folder', '--output')
    with pytest.raises(ValueError, match='is a file, not a folder'):
        check_output_file(tmp_path / 'file' / 'x.pt', '--output')
    with pytest.raises(ValueError, match='is an existing file'):
        check_output_dir(tmp_path / 'file', '--output')
    assert check_output_file(tmp_path / 'new' / 'deeper' / 'x.pt') == \
        tmp_path / 'new' / 'deeper' / 'x.pt'
    assert not (tmp_path / 'new').exists()
    if os.geteuid() != 0:  # root writes anywhere
        locked = tmp_path / 'locked'
        locked.mkdir(mode=0o500)
        with pytest.raises(ValueError, match='is not writable'):
            check_output_dir(locked / 'out', '--output')


def test_results_are_written_as_json_with_their_markdown_beside(tmp_path):
    from tvf_perception.atomic_io import atomic_write_results
    markdown_path = atomic_write_results(tmp_path / 'bench.json', {'a': [1, 2]}, '# A\n')
    assert markdown_path == tmp_path / 'bench.md'
    assert json.loads((tmp_path / 'bench.json').read_text()) == {'a': [1, 2]}
    assert markdown_path.read_text() == '# A\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['bench.json', 'bench.md']
