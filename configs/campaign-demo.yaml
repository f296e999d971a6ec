# The demo campaign: one trajectory along each stage axis, 25 points each,
# on the simulated bench. Its pairs xy, xz, yz compare directly with the
# bench's sim.stage.angles_deg.
name: demo
bench: bench-sim.yaml
trajectories:
  - {name: x, direction: x, start_mm: [21.4, 25, 25], step_mm: 0.3, points: 25}
  - {name: y, direction: y, start_mm: [25, 21.4, 25], step_mm: 0.3, points: 25}
  - {name: z, direction: z, start_mm: [25, 25, 21.4], step_mm: 0.3, points: 25}
acquisition:
  settle_s: 0.2
  samples_per_point: 8
  approach_mm: 0.05
  position_tolerance_mm: 0.001
analysis:
  threshold_deg: 0.05
output:
  dir: runs
