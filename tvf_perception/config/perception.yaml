# Perception settings shared by the sim bridge and the real-robot nodes.
#
# Background filter (paper, real robot): a fused heightmap cell lower than min_height_m
# above the table, or whose HSV value (max of R, G, B, 0..255) is below min_value, is
# background and gets colour 0 and height 0. The height threshold sits below the 5 mm
# stand tiles, so stands survive it. min_value 0 keeps every colour: raise it on the real
# table to drop dark shadows (tvf_perception.fusion.load_background_filter reads this).
background_filter:
  min_height_m: 0.0025
  min_value: 0.0

# Robust fusion for a real RGB-D camera (tvf_perception.fusion.RobustFusionConfig; read by
# load_robust_fusion). enabled false = the exact max-height fusion of the paper's
# simulation. Each camera's table plane is fitted to its points within search_band_m of
# z = 0 (inlier bands tightened in turn) and the camera re-levelled onto it; a camera with
# no plane within max_tilt_deg / max_offset_m of the calibration is skipped and reported.
# A cell's height per camera is the mean of its points within top_band_m (or
# noise_band_factor x that camera's table residual) of its highest point; a camera higher
# than all the others by more than agreement_m is outvoted; foreground cells need
# min_neighbors foreground neighbours.
robust_fusion:
  enabled: true
  top_band_m: 0.002
  noise_band_factor: 3.0
  agreement_m: 0.01
  min_neighbors: 2
  table:
    search_band_m: 0.04
    inlier_bands_m: [0.015, 0.006, 0.003]
    noise_factor: 3.0
    sample_points: 8000
    min_points: 200
    min_inlier_fraction: 0.3
    max_tilt_deg: 6.0
    max_offset_m: 0.04

# Temporal filter (tvf_perception.temporal_filter): each camera's depth is the per-pixel
# median over the last `frames` frames of the scene at rest (a pixel needs valid depth in
# min_valid_fraction of them), its colour their mean; 1 = off. A frame in which more than
# motion_fraction of the pixels differ from the window's first frame by more than motion_m at
# 1 m depth (times the depth squared, as stereo noise grows) shows a scene that moved: the
# perception node then starts the window afresh. SimWorld takes
# `frames` frames per observation when its sensor model is on. 8 frames: 0.27 s of a 30 fps
# D4xx, chosen by measurement (docs/perception_robustness.md). The simulated graph sets the
# perception node's temporal_frames to 1 (params/perception_sim.yaml): the sim cameras render
# at 2 Hz.
temporal_filter:
  frames: 8
  min_valid_fraction: 0.25
  motion_m: 0.025
  motion_fraction: 0.02
