# Step 1a of the seed paper's dispensing demo: the left arm reaches the pre-grasp pose above
# the medication vial (tool pointing down, 60 mm above the vial cap). A pose goal: IK gives
# several collision-free arm configurations, any of which the planner may reach.
name: reach_vial
robot: medarm
scene: ../scenes/pharmacy.yaml
group: left_arm                # SRDF group: left_joint1..7 (the torso stays where start puts it)
start: ready
goal:
  pose: "0.50 0.30 0.73 0 1 0 0"   # x y z qw qx qy qz in medarm's base frame
  chain: left_arm
  ik_solutions: 4
planner: {name: RRTConnect, time_limit: 1.0}
