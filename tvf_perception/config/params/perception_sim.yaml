# perception_node against the pybullet sim bridge (over perception.yaml); the launch file
# passes tvf_sim_bridge's config/sim_cameras.yaml as calibration_file.
/**:
  ros__parameters:
    # The simulated arm (as executor_sim.yaml); sim_cameras.yaml hangs from fer_link0.
    robot: panda
    # Between processes only reliable delivery gets megabyte images through.
    reliable_images: true
    # The sim bridge's cameras render at 2 Hz (exact images unless its sensor model is on):
    # a temporal window of several frames would hold each map back by seconds.
    temporal_frames: 1
