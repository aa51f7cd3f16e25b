# Parameters of tvf_executor's executor_node against the pybullet sim bridge (tvf-demo, the
# sim launch file, the integration tests, bench_graph); everything not set here keeps the
# real-robot value of executor.yaml (the node's defaults).
/**:
  ros__parameters:
    # The simulated arm: the pybullet Panda (sim_bridge.yaml uses the same robot).
    robot: panda
    # Watchdogs for the pybullet bridge on a small machine. The bridge is one Python process
    # whose physics catch-up and camera renders can hold it for up to about a second on two
    # busy cores, which the real-robot values (made for 1 kHz joint states) take for a dead
    # robot. The joint-state watchdog stays well inside the motion deadline, so a robot that
    # really goes silent is still reported as such. The simulated gripper is a service of
    # that same process: on a machine loaded far past its two cores its answer took more
    # than 3 s in 4 of 205 graph steps (bench/results/graph_vs_evaluate.md), each a lost
    # episode, so it gets the motion deadline too. A missing service is still found at once.
    joint_state_timeout_s: 2.0
    motion_timeout_s: 6.0
    suction_timeout_s: 6.0
    # Simulation may run fast: 0.9 of the joint limits, a tip speed ceiling the motions
    # never reach (about 0.9 m/s at most) and no separate slow final approach.
    safety_factor: 0.9
    max_tip_speed_m_s: 1.5
    final_approach_distance_m: 0.0
