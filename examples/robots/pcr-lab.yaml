# pcr-lab: the planar PCR of the thesis (seeds/001, §3.3) with the values of the thesis's own
# lab configuration: bases (-0.171, -0.187) and (0.662, -0.187) [m] (0.833 m apart),
# l = 0.85 m, r_m = 0.01108 m; the other parameters as in pcr.yaml.
# Robot frame: the thesis's planar workspace ("robot") frame, metres (origin at the table
# marker O_1, x towards marker O_3, y towards O_2); the bases lie below the workspace (y < 0).
#
# Every test-trajectory point (x 0.05-0.44 m, y 0.05-0.40 m) lies between the exclusion radius
# (2 sin(l kmax / 2) / kmax = 0.00023 m: at kmax = 7.39 1/m a 0.85 m arm almost closes into a
# full circle) and l = 0.85 m of both bases (trajectory points 0.324-0.784 m away; the whole
# box 0.324-0.848 m, its corners (0.44, 0.40) and (0.05, 0.40) within 2 mm of l; see README.md). Home (both arms straight, kappa = 0) puts
# O_ee at (0.2455, 0.554).
name: pcr-lab
pcr:
  arm_length: 0.85            # l [m]
  bases: [[-0.171, -0.187], [0.662, -0.187]]   # O_i [m], robot frame
  tendon_offset: 0.011        # l_t [m]
  gear_ratio: 64              # G
  spindle_radius: 0.01108     # r_m [m]
  max_curvature: 7.39         # [1/m]
  beam: {material: "1095 spring steel", thickness: 0.000508, width: 0.01905, youngs_modulus: 200.0e9}   # 0.020 in x 0.75 in, E [Pa]
