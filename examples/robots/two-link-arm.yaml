# two-link-arm: the planar 2-DOF arm of the seed paper's observer comparison (its Fig. 12).
# Kinematics and inertials in two-link-arm.urdf (our parameters: the paper gives none):
# l1 = l2 = 0.5 m, m1 = 2.0 kg, m2 = 1.5 kg thin rods, joints about parallel horizontal axes,
# moving in the vertical x-z plane of `base` (gravity -z). Units: m, rad, kg.
name: two-link-arm
urdf: two-link-arm.urdf
chains:
  arm: base -> tool
