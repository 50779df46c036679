# Step 1c of the seed paper's dispensing demo: the left arm, having lifted the pressed-off
# aluminium cap just above the vial, lowers it into the collection box (tool 20 mm below the
# rim). The straight joint-space line would drag the arm through the box wall, so the planner
# has to lift over it. Two alternative goals (the tool turned either way about the vertical),
# one IK solution each (the one found from the start: the nearest arm posture; more solutions
# would add far postures the planner may prefer when they are reachable in a straight line).
name: discard_cap
robot: medarm
scene: ../scenes/pharmacy.yaml
group: left_arm
# left_joint1..7 (rad): tool at (0.50, 0.30, 0.70) pointing down, just above the vial cap.
start: [0.1993, -0.9006, -0.0024, -0.1569, 0.0038, -0.5133, 0.1944]
goals:
  - {pose: "0.70 0.42 0.67 0 1 0 0", chain: left_arm, ik_solutions: 1}
  - {pose: {xyz: [0.70, 0.42, 0.67], rpy: [3.14159265, 0, 1.57079633]}, chain: left_arm, ik_solutions: 1}
planner: {name: RRTConnect, time_limit: 1.0}
