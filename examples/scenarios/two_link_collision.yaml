# The seed paper's Fig. 12 comparison (dual-arm paper, section 4.4): a 2-DOF arm hit by a
# collision while it moves; the second-order observer (Eq. 18) against the improved observer
# (Eq. 20), with the first-order observer as the baseline. Every field is documented in
# README.md next to this file. SI units: s, rad, rad/s, N m.
name: two_link_collision
description: 5 N m collision step on joint 2 of the two-link arm during a sinusoidal motion
robot: two-link-arm
chain: arm
duration: 4.0                 # s; the collision at 2 s, released at 3 s
sample_period: 0.001          # s (1 kHz control and observer loop)
integrator: {rel_tol: 1.0e-6, abs_tol: 1.0e-8}
reference:
  type: sinusoid
  center: [0.3, 0.9]          # rad
  terms:
    - {amplitude: [0.3, 0.4], frequency: [0.25, 0.4], phase: [0, 0]}   # rad, Hz, rad
controller:
  type: pd-gravity
  kp: [400, 200]              # N m/rad
  kd: [40, 10]                # N m s/rad
  torque_limit: 50            # N m (the URDF effort)
plant:
  friction:
    coulomb: [0.5, 0.3]       # N m
    viscous: [0.2, 0.1]       # N m s/rad
    smoothing_velocity: 0.01  # rad/s: the Coulomb sign is tanh(q'/0.01)
model_error:
  mass_scale: 1.1             # the observers' and controller's model: every mass +10 %
  friction_scale: 0.8         # ... and 80 % of the true friction
sensors:
  encoder_counts_per_rev: 131072   # 17-bit motor encoder ...
  gear_ratio: 100                  # ... behind a 100:1 gear: 4.8e-7 rad per count at the joint
  velocity: difference             # q' = backward difference of the quantised q, unfiltered
  torque_noise: 0.1           # N m, 1 sigma, per joint
  seed: 1
events:
  - {type: torque, joint: 2, start: 2.0, duration: 1.0, torque: 5.0}
observers:
  - {kind: first-order, gain_k: 50}
  - {kind: second-order, name: eq18, k1: 2500, k2: 0.02}
  - {kind: improved, name: eq20}
detection:
  signal: discrete
  sigma_factor: 5
false_alarm:
  duration: 600
  integrator: rk4
