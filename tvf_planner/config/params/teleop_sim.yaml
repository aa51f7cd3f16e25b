# teleop_node in the simulated cell (over teleop.yaml).
/**:
  ros__parameters:
    # The simulated arm (as executor_sim.yaml): clicks and commands in fer_link0.
    robot: panda
