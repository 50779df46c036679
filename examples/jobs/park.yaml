# Joint-space move between SRDF group states: both arms from `ready` (tools above the table)
# to `home` (arms raised, tools pointing forward), e.g. to park the robot after a session.
name: park
robot: medarm
scene: ../scenes/pharmacy.yaml
group: both_arms
start: ready
goal: home
planner: {name: RRTConnect, time_limit: 1.0}
