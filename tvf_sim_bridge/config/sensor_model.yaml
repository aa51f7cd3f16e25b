# Sensor model profiles of the simulated RGB-D cameras (tvf_sim_bridge.sensor_model).
# Pick one by name: SimWorld(sensor_model=...), sim_bridge_node's parameter sensor_model,
# tvf-evaluate / tvf-generate-demos --sensor-model NAME. "off" (the default everywhere)
# renders exact images. Every field is documented in SensorModelConfig; a field left out
# is off.
#
# Depth noise follows Intel's RMS formula sigma_z = z^2 * subpixel / (focal_px * baseline)
# (../shared/REFERENCE.md section 9): D415 (55 mm baseline, 65 deg HFOV at 1280 px:
# focal 1004.6 px) 1.45 mm at 1 m, D435 (50 mm, 90 deg at 848 px: 424 px) 3.77 mm at 1 m.
# This cell's cameras see the workspace from 0.8 to 1.2 m.
#
# calibration_errors: the camera renders from its calibration pose moved by translation_m
# and rotated by rotation_deg about its optical centre. Sizes given as single numbers get a
# random direction and axis drawn from the profile's seed; lists of 3 are exact vectors in
# the optical frame (x right, y down, z forward).
profiles:
  d415: &d415
    depth_baseline_m: 0.055
    depth_focal_px: 1004.6
    depth_subpixel: 0.08
    quantize_mm: true
  d435: &d435
    depth_baseline_m: 0.050
    depth_focal_px: 424.0
    depth_subpixel: 0.08
    quantize_mm: true
  d435_x2:
    <<: *d435
    depth_noise_scale: 2.0
  holes: &holes
    quantize_mm: true
    hole_fraction: 0.03
    hole_size_px: 4
    edge_jump_m: 0.01
    edge_dropout: 0.3
    flying_pixel: 0.2
    left_band_px: 8
  color: &color
    exposure_sigma: 0.1
    color_noise_sigma: 4.0
  calib_0.5:
    calibration_errors: [{camera: left, translation_m: 0.005, rotation_deg: 0.5}]
  calib_1:
    calibration_errors: [{camera: left, translation_m: 0.01, rotation_deg: 1.0}]
  calib_2:
    calibration_errors: [{camera: left, translation_m: 0.02, rotation_deg: 2.0}]
  # The must-show row: D435 noise, holes and edge effects, colour noise and exposure, and
  # the left camera 1 cm / 1 deg off its calibration, together.
  d4xx_combined:
    <<: [*d435, *holes, *color]
    calibration_errors: [{camera: left, translation_m: 0.01, rotation_deg: 1.0}]
  # The same camera with an exact calibration: what training demonstrations are recorded
  # through (with a sensor seed other than the test rows'), so that a model never sees
  # the calibration error it is tested against.
  d4xx_noise:
    <<: [*d435, *holes, *color]
