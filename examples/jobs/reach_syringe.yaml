# Step 2a: the right arm reaches down to the syringe lying across its rack, the tool turned so
# that the gripper closes across the barrel.
name: reach_syringe
robot: medarm
scene: ../scenes/pharmacy.yaml
group: right_arm
start: ready
goal:
  pose: {xyz: [0.50, -0.30, 0.70], rpy: [3.14159265, 0, 1.57079633]}
  chain: right_arm
planner: {name: RRTConnect, time_limit: 1.0}
