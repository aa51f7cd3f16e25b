# planner_node in the simulated cell (over planner.yaml).
/**:
  ros__parameters:
    # The simulated arm (as executor_sim.yaml): commands in its base frame, fer_link0.
    robot: panda
