# Step 1b: the right arm moves to the bottle opener's press head right of the syringe rack (tool
# pointing down, 55 mm above the head).
name: reach_opener
robot: medarm
scene: ../scenes/pharmacy.yaml
group: right_arm
start: ready
goal:
  pose: "0.62 -0.40 0.85 0 1 0 0"
  chain: right_arm
planner: {name: RRTConnect, time_limit: 1.0}
