# A Monte Carlo study (SPEC §7): 2000 simulated campaigns of an 82.7° stage
# measured with the paper's sensors (10 µm), beams tilted within ±10°, the
# block within ±1°; 25 points × 0.3 mm per axis. Prints bias, SD, 95 %
# error of each angle and the coverage of ±U.
# Run: orthod simulate configs/study-monte-carlo.yaml [--json]
study: monte-carlo
campaigns: 2000
seed: 1
stage:
  angles_deg: {xy: 82.7, xz: 82.7, yz: 82.7}
  positioning_sd_mm: 0.0005
sensors:
  model: HG-C1030
  noise_sd_mm: 0.01
  tilt_deg: {distribution: uniform, value: 10}
gauge_block:
  rotation_deg: {distribution: uniform, value: 1}
encoders: {resolution_mm: 0.0001}
samples_per_point: 1
trajectories:
  - {name: x, direction: x, step_mm: 0.3, points: 25}
  - {name: y, direction: y, step_mm: 0.3, points: 25}
  - {name: z, direction: z, step_mm: 0.3, points: 25}
analysis:
  uncertainty: {method: closed-form, k: 2}
