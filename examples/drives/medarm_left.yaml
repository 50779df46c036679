# Drives of the medarm left arm chain (torso_yaw + left_joint1..7) for `trajcal execute`:
# one CiA 402 node per joint on one CAN bus. Format (apps/cmd_execute.cpp):
#   bitrate [bit/s], cycle_rate [Hz] (the plan is resampled to it), heartbeat_period_ms,
#   following_error_limit [rad], start_tolerance [rad], stop_deceleration [rad/s^2],
#   acceleration_limit [rad/s^2] (URDF has none), observer_threshold [N m], torque_feedback,
#   joints: NAME: {node: 1..127, counts_per_radian, acceleration_limit, gear_ratio}.
# Bus budget: 8 drives with the fixed PDO mapping (TPDO2 with current and torque actual) need
# ~2.7 Mbit/s at 1 kHz, so on a real 1 Mbit/s bus `trajcal execute` refuses 1000 Hz; 250 Hz
# is a warning (77 %), 200 Hz fits (62 %). The simulated bus is not bandwidth-limited (the
# budget is printed, not enforced). Use cycle_rate: 200 on hardware, or split the arm over
# several buses.
bitrate: 1000000
cycle_rate: 1000
heartbeat_period_ms: 20
following_error_limit: 0.05
start_tolerance: 0.01
stop_deceleration: 5.0
acceleration_limit: 10.0
observer_threshold: 20.0
joints:
  torso_yaw:   {node: 1, counts_per_radian: 166886.0537, acceleration_limit: 3.0}
  left_joint1: {node: 2, counts_per_radian: 166886.0537}
  left_joint2: {node: 3, counts_per_radian: 166886.0537}
  left_joint3: {node: 4, counts_per_radian: 166886.0537}
  left_joint4: {node: 5, counts_per_radian: 166886.0537}
  left_joint5: {node: 6, counts_per_radian: 166886.0537}
  left_joint6: {node: 7, counts_per_radian: 166886.0537}
  left_joint7: {node: 8, counts_per_radian: 166886.0537}
