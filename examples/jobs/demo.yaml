# The demo batch (`make demo`): the seed paper's drug-dispensing session on the bundled medarm
# robot in examples/scenes/pharmacy.yaml, one plan job per motion.
#   trajcal batch examples/jobs/demo.yaml --out out/demo --threads 2
# Defaults apply to every job unless the job sets the field itself.
defaults:
  planner: {verify_clearance: 0.005, time_limit: 1.0}   # keep verified paths 5 mm off obstacles
  smoothing: {velocity_scale: 0.5, acceleration: 2.0, jerk: 20.0, sample_period: 0.001}
jobs:
  - reach_vial.yaml       # 1a left arm to the vial (pose goal, IK alternatives)
  - reach_opener.yaml     # 1b right arm to the bottle opener
  - discard_cap.yaml      # 1c left arm lowers the cap into the collection box (over its wall)
  - reach_syringe.yaml    # 2a right arm to the syringe
  - handover.yaml         # both tools meet above the table (dual-arm pose goal)
  - carry_tray.yaml       # coordinated two-handed move, relative pose held
  - park.yaml             # joint-space move between the SRDF states ready -> home
