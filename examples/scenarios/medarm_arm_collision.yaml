# 7-DOF: medarm's left seed-arm (the torso held still: the chain starts at the shoulder mount,
# z up) tracking a multi-sine with computed-torque control; a torque pulse on the elbow, then
# the tool runs into a horizontal plane (a padded table top, 5 kN/m) that appears at 6 s and is
# reached at ~8.9 s. Every field is documented in README.md next to this file. SI units.
name: medarm_arm_collision
description: medarm left arm, torque pulse on joint 4 and the tool against a stiff plane
robot: medarm
chain: left_mount:left_tool
duration: 10.0
sample_period: 0.001
integrator: {rel_tol: 1.0e-5, abs_tol: 1.0e-7}
reference:
  type: sinusoid
  center: [0.2, 0.6, 0.0, 1.2, 0.0, 0.5, 0.0]
  terms:
    - amplitude: [0.3, 0.2, 0.3, 0.3, 0.4, 0.4, 0.5]
      frequency: [0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5]
      phase: 0
controller:
  type: computed-torque
  kp: 400
  kd: 40
  torque_limit: [176, 176, 110, 110, 110, 40, 40]
plant:
  friction:
    coulomb: [1.0, 1.0, 0.8, 0.8, 0.5, 0.3, 0.3]
    viscous: [0.5, 0.5, 0.3, 0.3, 0.2, 0.1, 0.1]
    smoothing_velocity: 0.01
model_error: {mass_scale: 1.1, friction_scale: 0.8}
sensors:
  encoder_counts_per_rev: 131072
  gear_ratio: 100
  velocity: difference
  torque_noise: 0.1
  seed: 1
events:
  - {type: torque, joint: 4, start: 3.0, duration: 0.5, torque: 5.0}
  - type: plane-contact
    point: [0, 0, 0.95]       # m, in left_mount (the shoulder mount frame, z up)
    normal: [0, 0, 1]         # free space above
    tip_offset: [0, 0, 0]     # the left_tool origin touches
    stiffness: 5000           # N/m
    damping: 50               # N s/m
    start: 6.0
observers:
  - {kind: first-order}
  - {kind: second-order, name: eq18}
  - {kind: improved, name: eq20}
detection: {sigma_factor: 5}
false_alarm: {duration: 30, integrator: cvode}   # the RK4 plant is too coarse for the light wrist links
