# Made by `orthod plan configs/bench-sim.yaml -o configs/campaign-decide.yaml`.
# Predicted: U xy 0.0106°, xz 0.0106°, yz 0.0106° (target 0.0125°), about 0.9 min.
name: decide
bench: bench-sim.yaml
trajectories:
- name: x
  direction: x
  start_mm:
  - 20.257
  - 25.0
  - 25.0
  step_mm: 0.306
  points: 32
- name: y
  direction: y
  start_mm:
  - 25.0
  - 20.257
  - 25.0
  step_mm: 0.306
  points: 32
- name: z
  direction: z
  start_mm:
  - 25.0
  - 25.0
  - 20.257
  step_mm: 0.306
  points: 32
acquisition:
  settle_s: 0.1
  samples_per_point: 121
  approach_mm: 0.05
  position_tolerance_mm: 0.001
  passes: 1
analysis:
  threshold_deg: 0.05
output:
  dir: runs
