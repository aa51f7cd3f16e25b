"""Fixtures of the executor tests: each shipped robot description, and its kinematics."""

import pytest

from tvf_executor.kinematics import PandaKinematics
from tvf_executor.robot import load_robot_description, ROBOTS


# Every limit check runs for each shipped robot description.
@pytest.fixture(scope='module', params=ROBOTS)
def robot(request):
    return load_robot_description(robot=request.param)


@pytest.fixture(scope='module')
def kinematics(robot):
    """The kinematics of `robot` (a module that tests one arm only defines its own)."""
    with PandaKinematics(robot) as arm:
        yield arm
