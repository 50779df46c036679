# A coordinated two-handed move: both hands hold the medication tray (grasps 0.20 m either side
# of its centre) and lift it 0.15 m, 0.10 m forward and turned by 20 degrees about the
# vertical, keeping the relative pose of the two tools fixed (held-object IK at every step).
# In `ready` the tools already hold the tray at object_from, so the move starts at the start.
name: carry_tray
robot: medarm
scene: ../scenes/pharmacy.yaml
start: ready
coordinated:
  object_from: "0.40 0 0.75 0 1 0 0"
  object_to: {xyz: [0.50, 0.05, 0.90], rpy: [3.14159265, 0, 0.34906585]}
  grasp_left: "0 0.2 0.05 1 0 0 0"
  grasp_right: "0 -0.2 0.05 1 0 0 0"
  steps: 20
