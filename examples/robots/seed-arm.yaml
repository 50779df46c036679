# seed-arm: the 7-DOF arm of the dual-arm seed paper (seeds/000, §3.1.1), as a standard DH table.
#
#   Standard DH, row i:  T(i-1, i) = Rz(theta + q_i) Tz(d) Tx(a) Rx(alpha)
#   Lengths in m; theta, alpha, lower, upper in deg and velocity in deg/s (angle_unit: deg);
#   effort in Nm.
#
# The paper's link lengths D1..D4 [m] map onto the table as
#   D1 = 0.340  base -> shoulder            row 1 d
#   D2 = 0.200  shoulder -> joint 3         row 3 d = D2 + D3 = 0.400 (joint 3 turns about the
#   D3 = 0.200  joint 3 -> elbow                       upper-arm axis, so D2 and D3 add up)
#   D4 = 0.400  elbow -> wrist centre       row 5 d
# and the theta offsets of rows 1 and 4 (90 deg) are what makes the origin of frame 7 (the
# wrist centre; joints 5-7 form a spherical wrist, all three axes meet there) equal the paper's
# Eq. 5 exactly (si = sin qi, ci = cos qi):
#   px = D2 s1 s2 + D3 s1 s2 - D4 (c4 (c1 s3 + s1 c2 c3) - s1 s2 s4)
#   py = -D4 (c4 (s1 s3 - c1 c2 c3) + c1 s2 s4) - D2 c1 s2 - D3 c1 s2
#   pz = D1 + D2 c2 + D3 c2 + D4 (c2 s4 + s2 c3 c4)
# (checked numerically on random configurations: max difference 2.8e-16 m). The paper's
# orientation equations are garbled by OCR; the wrist rows 5-7 are a consistent spherical wrist
# instead. At q = 0 the upper arm points along z0 and the forearm along +y0:
# wrist centre = (0, 0.400, 0.740).
#
# Limits and velocities are the paper's; efforts are plausible values for an arm of this size
# (the paper gives none). The chain tip is link7 = DH frame 7 = the wrist centre (no tool).
name: seed-arm
dh:
  convention: standard
  angle_unit: deg
  base_link: base
  joints:
    - {name: joint1, link: link1, type: revolute, theta: 90, d: 0.340, a: 0.0, alpha: 90, lower: -170, upper: 170, velocity: 98, effort: 176}
    - {name: joint2, link: link2, type: revolute, theta: 0, d: 0.0, a: 0.0, alpha: -90, lower: -120, upper: 120, velocity: 98, effort: 176}
    - {name: joint3, link: link3, type: revolute, theta: 0, d: 0.400, a: 0.0, alpha: 90, lower: -170, upper: 170, velocity: 100, effort: 110}
    - {name: joint4, link: link4, type: revolute, theta: 90, d: 0.0, a: 0.0, alpha: 90, lower: -120, upper: 120, velocity: 130, effort: 110}
    - {name: joint5, link: link5, type: revolute, theta: 0, d: 0.400, a: 0.0, alpha: -90, lower: -170, upper: 170, velocity: 140, effort: 110}
    - {name: joint6, link: link6, type: revolute, theta: 0, d: 0.0, a: 0.0, alpha: 90, lower: -120, upper: 120, velocity: 180, effort: 40}
    - {name: joint7, link: link7, type: revolute, theta: 0, d: 0.0, a: 0.0, alpha: 0, lower: -175, upper: 175, velocity: 180, effort: 40}
chains:
  arm: base -> link7
