# The paper's Section 5 experiment (Table 4): six groups of three virtual
# trajectories on an orthogonal stage, whose pairwise angles are all equal to
# the group's θ = 90°, 88.578°, 87.137°, 85.682°, 84.213°, 82.728°.
#
# How the directions are made. Group g has three unit vectors d_x, d_y, d_z,
# each inclined by a small angle to its stage axis, in the symmetric form of
# the paper's Table 2 trajectories: d_x = (a, b, b), d_y = (b, a, b),
# d_z = (b, b, a). All three pairwise angles are θ when the Gram matrix
# DᵀD = (1 − c)·I + c·11ᵀ with c = cos θ. D is symmetric, so D = √(DᵀD): the
# eigenvalues of the Gram matrix are 1 + 2c (along 11ᵀ) and 1 − c (twice),
# which gives exactly
#     b = (√(1 + 2c) − √(1 − c)) / 3,   a = √(1 − c) + b,   a² + 2b² = 1.
# (For θ = 88.578° this is the tilt 0.9994° from the axis, direction angles
# (0.9994°, 89.2933°, 89.2933°): Table 2's Case I trajectories.) The vectors
# below are those values at full double precision; orthod normalises them.
#
# Every line has 25 points 0.3 mm apart (7.2 mm of travel) and is centred on
# the bench's zero point (25, 25, 25) mm, where every sensor reads mid-range:
# start_mm = (25, 25, 25) − 3.6 mm · d. So every point and approach point stays
# within ±3.7 mm of mid-range on the ±5 mm sensors (`orthod check` confirms).
#
# All 18 trajectories run in one campaign; orthod computes all 153 pairs. A
# group's own pairs are g<N>x–g<N>y, g<N>x–g<N>z and g<N>y–g<N>z (pairs
# "g1xg1y", "g1xg1z", "g1yg1z" in results.json); the report lists them per
# group against the group's θ, as in Table 4.
name: paper-table4
bench: bench-sim-table4.yaml
trajectories:
  # group 1: theta = 90.0° (each line 0.0000° from its axis)
  - {name: g1x, step_mm: 0.3, points: 25, start_mm: [21.4000, 25.0000, 25.0000],
     direction: [1.0, 0.0, 0.0]}
  - {name: g1y, step_mm: 0.3, points: 25, start_mm: [25.0000, 21.4000, 25.0000],
     direction: [0.0, 1.0, 0.0]}
  - {name: g1z, step_mm: 0.3, points: 25, start_mm: [25.0000, 25.0000, 21.4000],
     direction: [0.0, 0.0, 1.0]}
  # group 2: theta = 88.578° (each line 0.9994° from its axis)
  - {name: g2x, step_mm: 0.3, points: 25, start_mm: [21.4005, 24.9556, 24.9556],
     direction: [0.9998478650210237, 0.012333831782957253, 0.012333831782957253]}
  - {name: g2y, step_mm: 0.3, points: 25, start_mm: [24.9556, 21.4005, 24.9556],
     direction: [0.012333831782957253, 0.9998478650210237, 0.012333831782957253]}
  - {name: g2z, step_mm: 0.3, points: 25, start_mm: [24.9556, 24.9556, 21.4005],
     direction: [0.012333831782957253, 0.012333831782957253, 0.9998478650210237]}
  # group 3: theta = 87.137° (each line 2.0005° from its axis)
  - {name: g3x, step_mm: 0.3, points: 25, start_mm: [21.4022, 24.9111, 24.9111],
     direction: [0.9993904957180704, 0.024684378343290736, 0.024684378343290736]}
  - {name: g3y, step_mm: 0.3, points: 25, start_mm: [24.9111, 21.4022, 24.9111],
     direction: [0.024684378343290736, 0.9993904957180704, 0.024684378343290736]}
  - {name: g3z, step_mm: 0.3, points: 25, start_mm: [24.9111, 24.9111, 21.4022],
     direction: [0.024684378343290736, 0.024684378343290736, 0.9993904957180704]}
  # group 4: theta = 85.682° (each line 3.0004° from its axis)
  - {name: g4x, step_mm: 0.3, points: 25, start_mm: [21.4049, 24.8668, 24.8668],
     direction: [0.9986291871958988, 0.03701179866244353, 0.03701179866244353]}
  - {name: g4y, step_mm: 0.3, points: 25, start_mm: [24.8668, 21.4049, 24.8668],
     direction: [0.03701179866244353, 0.9986291871958988, 0.03701179866244353]}
  - {name: g4z, step_mm: 0.3, points: 25, start_mm: [24.8668, 24.8668, 21.4049],
     direction: [0.03701179866244353, 0.03701179866244353, 0.9986291871958988]}
  # group 5: theta = 84.213° (each line 3.9995° from its axis)
  - {name: g5x, step_mm: 0.3, points: 25, start_mm: [21.4088, 24.8225, 24.8225],
     direction: [0.9975646511085751, 0.04931919939854427, 0.04931919939854427]}
  - {name: g5y, step_mm: 0.3, points: 25, start_mm: [24.8225, 21.4088, 24.8225],
     direction: [0.04931919939854427, 0.9975646511085751, 0.04931919939854427]}
  - {name: g5z, step_mm: 0.3, points: 25, start_mm: [24.8225, 24.8225, 21.4088],
     direction: [0.04931919939854427, 0.04931919939854427, 0.9975646511085751]}
  # group 6: theta = 82.728° (each line 4.9998° from its axis)
  - {name: g6x, step_mm: 0.3, points: 25, start_mm: [21.4137, 24.7781, 24.7781],
     direction: [0.9961950517212423, 0.06162555852124718, 0.06162555852124718]}
  - {name: g6y, step_mm: 0.3, points: 25, start_mm: [24.7781, 21.4137, 24.7781],
     direction: [0.06162555852124718, 0.9961950517212423, 0.06162555852124718]}
  - {name: g6z, step_mm: 0.3, points: 25, start_mm: [24.7781, 24.7781, 21.4137],
     direction: [0.06162555852124718, 0.06162555852124718, 0.9961950517212423]}
acquisition:
  settle_s: 0.2
  samples_per_point: 8
  approach_mm: 0.05
  position_tolerance_mm: 0.001
analysis:
  threshold_deg: 0.05
output:
  dir: runs
