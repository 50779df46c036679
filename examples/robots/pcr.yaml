# pcr: the planar parallel tendon-driven continuum robot of the thesis (seeds/001, §3.3):
# two spring-steel arms of length l whose tips meet at the end-effector O_ee; each arm bends with
# constant curvature kappa, driven by a tendon at offset l_t wound on a spindle of radius r_m
# behind a gearbox of ratio G (motor angle q = kappa G l l_t / r_m).
# Robot frame: the thesis's planar workspace ("robot") frame, metres (origin at the table
# marker O_1, x towards marker O_3, y towards O_2); the test trajectories lie in x 0.05-0.44 m,
# y 0.05-0.40 m, the bases below them (y < 0).
#
# The thesis gives only the 0.60 m base separation, not the base coordinates: our choice puts
# the bases symmetric about x = 0.25 (the centre of the test-trajectory workspace) at
# y = -0.15 m. With these bases every test-trajectory point lies between the exclusion radius
# (chord at max curvature, 2 sin(l kmax / 2) / kmax = 0.0499 m) and l = 0.80 m of both bases
# (trajectory points 0.224-0.673 m away, the whole box 0.224-0.743 m; see README.md).
# Home (both arms straight, kappa = 0) puts O_ee at (0.25, 0.592).
name: pcr
pcr:
  arm_length: 0.80            # l [m]
  bases: [[-0.05, -0.15], [0.55, -0.15]]   # O_i [m], robot frame (0.60 m apart)
  tendon_offset: 0.011        # l_t [m]
  gear_ratio: 64              # G
  spindle_radius: 0.011       # r_m [m]
  max_curvature: 7.39         # [1/m]
  beam: {material: "1095 spring steel", thickness: 0.000508, width: 0.01905, youngs_modulus: 200.0e9}   # 0.020 in x 0.75 in, E [Pa]
