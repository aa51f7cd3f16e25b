"""Panda suction pick-and-place execution: IK, ruckig trajectories, suction, grasp checks."""
