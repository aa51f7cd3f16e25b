"""Fixtures shared by every test package."""

import os
from pathlib import Path
import random

import pytest

from tvf_perception.workspace import load_workspace

REPO_ROOT = Path(__file__).resolve().parents[1]

# Node tests talk over DDS: a private domain per test session, discovery kept on this host,
# so two suites running at once (or a live robot on the network) never hear each other.
os.environ['ROS_DOMAIN_ID'] = os.environ.get('TVF_TEST_DOMAIN_ID', str(random.randint(1, 101)))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'


@pytest.fixture(scope='session')
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope='session')
def workspace():
    return load_workspace()
