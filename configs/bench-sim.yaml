# A simulated bench: the physical truth that the simulated devices follow.
# Frames: Q-UVW is the sensors' nominal frame; sensor a looks at the block's
# +U face, b at +V, c at +W. Lengths in mm, angles in degrees.
name: bench-sim
sim:
  seed: 20261212
  time_scale: 0                 # 0: virtual clock (no sleeping); 1: real time
  stage:
    home_mm: [25, 25, 25]     # where the stage powers up; the sensors read mid-range here
    # A deliberately non-orthogonal stage, so that the demo has something to find.
    angles_deg: {xy: 89.85, xz: 90.12, yz: 89.93}
    travel_mm: {x: [0, 50], y: [0, 50], z: [0, 50]}
    feed_mm_min: 300
    straightness_um: 0.5        # smooth straightness error of each axis (amplitude)
    positioning_sd_mm: 0.0005   # open-loop landing scatter; closed loop corrects it
    backlash_mm: 0.002
    settle_s: 0.05              # vibration after a move dies out over this time
    steps_per_mm: 1000          # the controller lands on whole steps ($100-$102)
    max_rate_mm_min: 1000       # GRBL's $11x: F is clamped to it
    accel_mm_s2: 50             # GRBL's $12x
    soft_limits: false          # true: $20=1, machine space [-travel length, 0]
                                # (travel_mm must then lie in it, e.g. [-50, 0])
  sensors:
    model: HG-C1030             # 30 ± 5 mm, as in the paper's experiment
    noise_sd_mm: 0.01           # the paper's sensor precision (10 µm)
    tilt_deg: {a: [1.0, 0.5], b: [-0.8, 0.6], c: [0.7, -0.9]}   # assembly errors
    sample_period_s: 0          # the ADC module's conversion period (ADAM-4017+: 0.1 s)
    drift_mm_per_min: 0         # reading drift as the bench warms (lab bench: ~0.001)
  encoders:
    resolution_mm: 0.0001       # grating rulers, 0.1 µm
  gauge_block:
    size_mm: [30, 30, 30]
    rotation_deg: [0.4, -0.3, 0.5]
    zero_at_mm: [25, 25, 25]    # every sensor reads mid-range with the stage here
