"""Fixtures shared by every test package."""

from pathlib import Path

import pytest

from tvf_perception.workspace import load_workspace

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope='session')
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope='session')
def workspace():
    return load_workspace()
