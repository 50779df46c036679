# A hand-over above the middle of the table: both tool frames meet, facing each other 80 mm
# apart (left tool pointing to -y, right tool to +y), with the torso free to turn.
name: handover
robot: medarm
scene: ../scenes/pharmacy.yaml
# default group: torso_yaw and both arms (15 joints)
start: ready
goal:
  left: "0.55 0.04 0.95 0.70710678 0.70710678 0 0"
  right: "0.55 -0.04 0.95 0.70710678 -0.70710678 0 0"
  ik_solutions: 4
planner: {name: RRTConnect, time_limit: 1.0}
