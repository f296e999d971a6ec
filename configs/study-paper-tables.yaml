# The paper's Section 4.3 sensitivity simulation: the ten cases of its Tables 2
# (cases I–V) and 3 (VI–X). The model is Section 4.2's (see orthod/study/sensitivity.py):
# a 12 mm cube rotated by (θu, θv, θw) about P6 = (0, 0, 0) with
# R = Rw(θw)·Rv(θv)·Ru(θu), sensors at M_A, M_B, M_C with L0 = 50 mm, beams
# and trajectories given by their direction angles (α, β, γ) in Q-UVW, deg.
# Table 3, Case X prints sensor C's γ as 0.0002: a misprint for 10.0002 (the
# cases are symmetric and a unit vector needs it). The paper does not print
# the step; the model is linear in the travel, so any step gives the same
# angles. Run: orthod simulate configs/study-paper-tables.yaml [--json]
study: sensitivity
gauge_block_mm: [12, 12, 12]          # L, W, H
sensor_offset_mm: 50                  # L0
cases:
  - name: I
    gauge_rotation_deg: [1.0, 1.0, 1.0]
    sensor_direction_angles_deg:
      a: [0.9965, 89.2954, 89.2954]
      b: [89.2954, 0.9965, 89.2954]
      c: [89.2954, 89.2954, 0.9965]
    trajectory_direction_angles_deg:
      x: [1.0006, 89.2925, 89.2925]
      y: [89.2925, 1.0006, 89.2925]
      z: [89.2925, 89.2925, 1.0006]
    step_mm: 0.2
    points: 25
  - name: II
    gauge_rotation_deg: [2.0, 2.0, 2.0]
    sensor_direction_angles_deg:
      a: [1.9925, 88.5912, 88.5912]
      b: [88.5912, 1.9925, 88.5912]
      c: [88.5912, 88.5912, 1.9925]
    trajectory_direction_angles_deg:
      x: [2.0006, 88.5855, 88.5855]
      y: [88.5855, 2.0006, 88.5855]
      z: [88.5855, 88.5855, 2.0006]
    step_mm: 0.2
    points: 25
  - name: III
    gauge_rotation_deg: [3.0, 3.0, 3.0]
    sensor_direction_angles_deg:
      a: [2.9972, 87.8812, 87.8812]
      b: [87.8812, 2.9972, 87.8812]
      c: [87.8812, 87.8812, 2.9972]
    trajectory_direction_angles_deg:
      x: [2.9994, 87.8796, 87.8796]
      y: [87.8796, 2.9994, 87.8796]
      z: [87.8796, 87.8796, 2.9994]
    step_mm: 0.2
    points: 25
  - name: IV
    gauge_rotation_deg: [4.0, 4.0, 4.0]
    sensor_direction_angles_deg:
      a: [4.0000, 87.1727, 87.1727]
      b: [87.1727, 4.0000, 87.1727]
      c: [87.1727, 87.1727, 4.0000]
    trajectory_direction_angles_deg:
      x: [4.0063, 87.1683, 87.1683]
      y: [87.1683, 4.0063, 87.1683]
      z: [87.1683, 87.1683, 4.0063]
    step_mm: 0.2
    points: 25
  - name: V
    gauge_rotation_deg: [5.0, 5.0, 5.0]
    sensor_direction_angles_deg:
      a: [4.9905, 86.4734, 86.4734]
      b: [86.4734, 4.9905, 86.4734]
      c: [86.4734, 86.4734, 4.9905]
    trajectory_direction_angles_deg:
      x: [5.0008, 86.4662, 86.4662]
      y: [86.4662, 5.0008, 86.4662]
      z: [86.4662, 86.4662, 5.0008]
    step_mm: 0.2
    points: 25
  - name: VI
    gauge_rotation_deg: [6.0, 6.0, 6.0]
    sensor_direction_angles_deg:
      a: [5.9978, 85.7628, 85.7628]
      b: [85.7628, 5.9978, 85.7628]
      c: [85.7628, 85.7628, 5.9978]
    trajectory_direction_angles_deg:
      x: [6.0022, 85.7597, 85.7597]
      y: [85.7597, 6.0022, 85.7597]
      z: [85.7597, 85.7597, 6.0022]
    step_mm: 0.2
    points: 25
  - name: VII
    gauge_rotation_deg: [7.0, 7.0, 7.0]
    sensor_direction_angles_deg:
      a: [7.0013, 85.0555, 85.0555]
      b: [85.0555, 7.0013, 85.0555]
      c: [85.0555, 85.0555, 7.0013]
    trajectory_direction_angles_deg:
      x: [6.9900, 85.0634, 85.0634]
      y: [85.0634, 6.9900, 85.0634]
      z: [85.0634, 85.0634, 6.9900]
    step_mm: 0.2
    points: 25
  - name: VIII
    gauge_rotation_deg: [8.0, 8.0, 8.0]
    sensor_direction_angles_deg:
      a: [8.0005, 84.3520, 84.3520]
      b: [84.3520, 8.0005, 84.3520]
      c: [84.3520, 84.3520, 8.0005]
    trajectory_direction_angles_deg:
      x: [8.0032, 84.3501, 84.3501]
      y: [84.3501, 8.0032, 84.3501]
      z: [84.3501, 84.3501, 8.0032]
    step_mm: 0.2
    points: 25
  - name: IX
    gauge_rotation_deg: [9.0, 9.0, 9.0]
    sensor_direction_angles_deg:
      a: [8.9997, 83.6494, 83.6494]
      b: [83.6494, 8.9997, 83.6494]
      c: [83.6494, 83.6494, 8.9997]
    trajectory_direction_angles_deg:
      x: [9.0016, 83.6481, 83.6481]
      y: [83.6481, 9.0016, 83.6481]
      z: [83.6481, 83.6481, 9.0016]
    step_mm: 0.2
    points: 25
  - name: X
    gauge_rotation_deg: [10.0, 10.0, 10.0]
    sensor_direction_angles_deg:
      a: [10.0002, 82.9468, 82.9468]
      b: [82.9468, 10.0002, 82.9468]
      c: [82.9468, 82.9468, 10.0002]   # printed 0.0002: misprint
    trajectory_direction_angles_deg:
      x: [10.0003, 82.9468, 82.9468]
      y: [82.9468, 10.0003, 82.9468]
      z: [82.9468, 82.9468, 10.0003]
    step_mm: 0.2
    points: 25
