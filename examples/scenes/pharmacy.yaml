# The seed paper's drug-dispensing demonstration (dual-arm paper §4.5, Fig. 13) around the
# bundled medarm robot: a dispensing table in front of the robot with a medication vial, a
# syringe in its rack, a bottle opener (a press that pops the aluminium cap) and a collection
# box for the caps. Compact scene format (examples/scenes/README.md); planning frame = medarm's
# `base` (on the floor under the torso axis, x forward, y left, z up); m, rad.
#
# medarm reference: shoulders at z = 0.90 m, y = +-0.20 m; in the SRDF `ready` state both tool
# frames are at (0.40, +-0.20, 0.80) pointing down; the torso box spans x +-0.15, y +-0.28,
# z 0.10..0.56. The table top is at z = 0.60, 0.20 m in front of the torso.
name: pharmacy
frame: base
objects:
  - id: table
    xyz: [0.65, 0.0, 0.0]
    shapes:
      - {box: [0.60, 1.20, 0.04], xyz: [0.0, 0.0, 0.58]}                     # top, z 0.56..0.60
      - {cylinder: {radius: 0.025, length: 0.56}, xyz: [-0.25, 0.55, 0.28]}  # legs
      - {cylinder: {radius: 0.025, length: 0.56}, xyz: [-0.25, -0.55, 0.28]}
      - {cylinder: {radius: 0.025, length: 0.56}, xyz: [0.25, 0.55, 0.28]}
      - {cylinder: {radius: 0.025, length: 0.56}, xyz: [0.25, -0.55, 0.28]}
  # Medication vial (left of centre), 15 mm radius, 60 mm tall, with its cap.
  - id: vial
    xyz: [0.50, 0.30, 0.60]
    shapes:
      - {cylinder: {radius: 0.015, length: 0.060}, xyz: [0, 0, 0.030]}
      - {cylinder: {radius: 0.016, length: 0.008}, xyz: [0, 0, 0.064]}
  # Syringe lying across its rack (right of centre): barrel along y, plunger behind it.
  - id: syringe
    xyz: [0.50, -0.30, 0.60]
    shapes:
      - {box: [0.06, 0.18, 0.02], xyz: [0, 0, 0.010]}                          # rack
      - {cylinder: {radius: 0.010, length: 0.100}, xyz: [0, 0.0, 0.032], rpy: [1.5707963, 0, 0]}
      - {cylinder: {radius: 0.004, length: 0.060}, xyz: [0, -0.080, 0.032], rpy: [1.5707963, 0, 0]}
  # Bottle opener: a bench press (foot, column, head) right of the syringe rack.
  - id: bottle_opener
    xyz: [0.62, -0.40, 0.60]
    shapes:
      - {box: [0.10, 0.10, 0.02], xyz: [0, 0, 0.010]}
      - {cylinder: {radius: 0.015, length: 0.16}, xyz: [0.03, 0, 0.100]}
      - {box: [0.08, 0.04, 0.03], xyz: [0.0, 0, 0.175]}
  # Collection box for the aluminium caps, open at the top (walls 8 mm).
  - id: collection_box
    xyz: [0.70, 0.42, 0.60]
    shapes:
      - {box: [0.16, 0.16, 0.008], xyz: [0, 0, 0.004]}
      - {box: [0.16, 0.008, 0.09], xyz: [0, 0.076, 0.045]}
      - {box: [0.16, 0.008, 0.09], xyz: [0, -0.076, 0.045]}
      - {box: [0.008, 0.16, 0.09], xyz: [0.076, 0, 0.045]}
      - {box: [0.008, 0.16, 0.09], xyz: [-0.076, 0, 0.045]}
