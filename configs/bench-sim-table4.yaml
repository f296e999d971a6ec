# The simulated bench of the paper's Section 5 experiment (Table 4).
# The paper assumes the stage axes O-XYZ orthogonal and measures *virtual*
# trajectories whose true angles are set by the commanded directions, so the
# stage here is exactly orthogonal: any measured deviation from a group's
# angle is the method's error. Sensors as in the paper: HG-C1030-like,
# 30 ± 5 mm range, 10 µm repeatability. Frames: Q-UVW is the sensors'
# nominal frame (sensor a looks at the block's +U face, b at +V, c at +W).
# Lengths in mm, angles in degrees.
name: bench-sim-table4
sim:
  seed: 20220504
  time_scale: 0                 # virtual clock: the campaign runs in well under a second
  stage:
    angles_deg: {xy: 90.0, xz: 90.0, yz: 90.0}
    travel_mm: {x: [0, 50], y: [0, 50], z: [0, 50]}
    feed_mm_min: 300
    straightness_um: 0.5        # smooth straightness error of each axis (amplitude)
    positioning_sd_mm: 0.0005   # open-loop landing scatter; closed loop corrects it
    backlash_mm: 0.002
    settle_s: 0.05
  sensors:
    model: HG-C1030             # 30 ± 5 mm
    noise_sd_mm: 0.01           # the paper's sensor precision (10 µm)
    # Small assembly errors of the sensor mounts, well inside the paper's
    # "weak influence" range (Table 2: < 4°).
    tilt_deg: {a: [0.6, -0.4], b: [-0.5, 0.7], c: [0.4, 0.5]}
  encoders:
    resolution_mm: 0.0001       # grating rulers, 0.1 µm
  gauge_block:
    # The paper's block is 90 × 5 × 5 mm; its 5 mm faces would leave a beam
    # when the block moves 3.6 mm sideways, so the simulated block is a
    # 30 mm cube: each beam stays on its face for every point of every group.
    size_mm: [30, 30, 30]
    rotation_deg: [0.3, -0.2, 0.4]
    zero_at_mm: [25, 25, 25]    # every sensor reads mid-range with the stage here
