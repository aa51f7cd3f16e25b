"""tvf-train: `tvf_planner.learning.train` with the simulator's check of GCTN's held-out
actions against the true poses of packaged tasks (valid_pick_rate, valid_action_rate)."""

import sys
from typing import Optional, Sequence

from tvf_planner.learning import train
from tvf_sim_bridge.action_validity import TaskStepValidity


def main(argv: Optional[Sequence[str]] = None) -> int:
    return train.main(argv, step_validity=TaskStepValidity())


if __name__ == '__main__':
    sys.exit(main())
