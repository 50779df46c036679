#pragma once
// ArmExecutor: runs a joint trajectory (the CSV of `trajcal traj` / `trajcal plan`: header
// `t,<joint names>`) on CiA 402 arm drives in cyclic synchronous position (hardware/cia402.hpp).
//
// Order of work, nothing is enabled before the plan passed (1):
//  1. validate_arm_plan: finite values, joint count, position / velocity / acceleration limits
//     (velocity and acceleration by first / second differences on the sample grid), the largest
//     step per sample (continuity), strictly increasing time. A plan whose sample period is not
//     the executor's (or is not uniform) is resampled onto the executor grid by cubic Hermite
//     interpolation with central-difference tangents (C1: no velocity jump at the plan's knots,
//     so the acceleration check stays meaningful); the limits are checked AFTER resampling.
//     Refusals name the sample index (of the executed grid), its time and the joint.
//  2. bring-up (Cia402Master: NMT, SDO configuration, CSP, Operation enabled), read the
//     positions; farther than start_tolerance from the plan's first sample: a quintic approach
//     move (rest to rest, duration from the velocity and acceleration limits scaled by
//     approach_speed_fraction) or, with allow_approach = false, a refusal (then disable).
//  3. the 1 kHz loop on absolute CLOCK_MONOTONIC deadlines (clock_nanosleep TIMER_ABSTIME). Per
//     cycle: receive every pending frame, master.update, targets, send. Monitors: following
//     error (measured position vs the target sent `feedback_lag_cycles` earlier, which is what
//     the CSP drive is tracking by then), the master's watchdogs (TPDO1 feedback timeout,
//     heartbeat, NMT state), drive faults, bus-off / transport errors, the collision observer
//     (below), the operator stop flag. Any trigger -> controlled stop: while the drives still
//     run, each joint's set-point velocity ramps to zero at stop_deceleration (per joint,
//     independently: the path is not kept), then quick stop, then disable voltage. When the
//     master itself faulted (it quick-stops the joints and freezes the targets) or the bus is
//     gone, the executor waits for standstill (bounded) and disables.
//  4. every cycle is one row of the log (preallocated before the loop, written after it with
//     write_file_atomically): t, phase, command, measured position / velocity, statusword,
//     power state, following error, observer residual, period error. Header comment lines give
//     the stop reason, so the log always says why it stopped. Optional candump -L log of all
//     traffic seen by the host.
//
// Collision observer: in CSP the motor torque is not on the bus, so the observer's torque is
// ESTIMATED from the model: tau_hat = inverse_dynamics(q_meas, qd_meas, qdd_cmd), i.e. the
// torque the drives need to follow the commanded acceleration. The first-order momentum observer
// (solvers/momentum_observer.hpp, friction compensation off since tau_hat has no friction either)
// then estimates tau_ext ~ D (qdd_true - qdd_cmd) + external torque - friction; |r_i| >
// observer_threshold[i] stops. Without a model (no inertials) it is disabled and the result says
// so.
//
// Bus "sim": one SimulatedCia402Drive per joint on a private VirtualBus (or params.sim.bus),
// stepped from the executor loop itself (same thread, after the host sent its frames): the
// drives read the frames of cycle k and answer with the TPDOs the host reads in cycle k + 1.
// Deterministic; the master runs on simulated time (cycle * sample_period) so the result does
// not depend on wall-clock jitter; the loop is still paced at 1 kHz unless sim.paced = false.
#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "hardware/cia402.hpp"
#include "hardware/virtual_bus.hpp"
#include "problems/dynamics.hpp"

namespace trajcal::can {

// Positions [rad] on a uniform grid t[k] = k * sample_period (after load + resample).
struct ArmPlan {
  std::vector<std::string> joint_names;
  double sample_period = 1e-3;
  std::vector<std::vector<double>> q;  // [sample][joint]
  int samples() const { return static_cast<int>(q.size()); }
};

// Reads a trajectory CSV (`t,<names>`; extra columns of other joints are ignored when every
// name of `joint_names` is a column; otherwise the columns after t are taken in order and must
// be joint_names.size()). Times as written (not resampled). Throws trajcal::Error
// "FILE:LINE: ...".
struct RawPlan {
  std::vector<std::string> joint_names;
  std::vector<double> t;
  std::vector<std::vector<double>> q;
};
RawPlan load_plan_csv(const std::string& path, const std::vector<std::string>& joint_names);

struct ArmLimits {
  std::vector<std::string> joint_names;
  std::vector<double> lower, upper;  // [rad]
  std::vector<double> velocity;      // [rad/s]
  std::vector<double> acceleration;  // [rad/s^2] (URDF has none: drives.yaml / default)
  double max_step = 0.01;            // [rad] per sample (continuity), <= 0: off
};

// Checks and resamples onto `sample_period`. Throws trajcal::Error naming sample, time, joint.
ArmPlan validate_arm_plan(const RawPlan& raw, const ArmLimits& limits, double sample_period);

// Faults of the simulated bus, for tests (simulated time [s]; < 0 / 1e300 = off).
struct SimulatedFaults {
  int drive_fault_joint = -1;
  double drive_fault_time = 1e300;
  int drop_feedback_joint = -1;  // the drive goes silent
  double drop_feedback_time = 1e300;
  int delay_feedback_joint = -1;
  int delay_feedback_cycles = 0;
  double bus_off_time = 1e300;
  double malformed_from = 1e300;  // one malformed TPDO1 (wrong length) per cycle from then on
  // Collision emulation (simulated_drives has no external-torque input): from this time the
  // joint's measured position is offset by a growing error (collision_rate [rad/s]) and its
  // measured velocity by -collision_rate, as if the link were pushed back (seen by the
  // following-error monitor and by the observer through the momentum).
  int collision_joint = -1;
  double collision_time = 1e300;
  double collision_rate = 0.5;
};

struct SimulatedBusOptions {
  std::vector<double> initial_positions;  // [rad] per joint; empty: the plan's first sample
  double load_inertia = 0.05;             // [kg m^2] per joint at the gearbox output
  bool paced = true;                      // false: as fast as possible (tests)
  std::shared_ptr<VirtualBus> bus;        // null: a private bus
  SimulatedFaults faults;
};

struct ArmExecutorParameters {
  ArmLimits limits;
  std::string bus = "sim";                // sim | virtual:NAME | socketcan:IFACE | slcan:DEV
  int bitrate = 1000000;                  // [bit/s]
  std::vector<int> node_ids;              // per joint; empty: 1..n
  std::vector<double> counts_per_radian;  // per joint; empty: 2^20 / rev
  double sample_period = 1e-3;            // [s]
  double following_error_limit = 0.05;    // [rad]
  int feedback_lag_cycles = 2;            // see the header comment (1..15)
  double feedback_timeout = 0.01;         // [s] TPDO1 watchdog
  double start_tolerance = 0.01;          // [rad]
  bool allow_approach = true;             // false: refuse when not within start_tolerance
  double approach_speed_fraction = 0.25;  // of the velocity / acceleration limits
  double stop_deceleration = 5.0;         // [rad/s^2] set-point ramp of the controlled stop
  double stop_timeout = 2.0;              // [s] quick stop -> standstill, then disable anyway
  double bring_up_timeout = 5.0;          // [s]
  bool realtime = true;                   // try SCHED_FIFO + mlockall (never fails)
  std::string log_dir;                    // empty: no files
  bool candump = false;                   // also write DIR/execute.candump.log
  // Collision observer (null: disabled). Chain order = joint order.
  std::shared_ptr<const RigidBodyModel> observer_model;
  double observer_gain = 50.0;                   // [1/s] first-order K
  std::vector<double> observer_threshold;        // [N m] per joint (1 entry: all); empty: 10 N m
  const std::atomic<bool>* stop_flag = nullptr;  // operator stop (e.g. set by SIGINT)
  // Test hook, called at the end of every cycle with the cycle index (must not allocate).
  std::function<void(long cycle)> cycle_hook;
  SimulatedBusOptions sim;
  Cia402MasterConfig master;  // timeouts; joints are filled from the fields above
};

enum class StopReason {
  Finished,
  PlanRejected,
  BusBudget,
  BringUpFailed,
  StartTooFar,
  FollowingError,
  FeedbackTimeout,
  HeartbeatLost,
  DriveFault,
  BusError,
  Collision,
  OperatorStop,
  LogFull,
};
const char* stop_reason_name(StopReason reason);  // "finished", "following-error", ...

struct ArmExecutorResult {
  StopReason reason = StopReason::Finished;
  std::string message;      // why, naming joint / sample
  std::string final_state;  // master state at the end ("Stopped", "Idle", ...)
  long cycles = 0;          // executed (= log rows)
  long plan_samples_streamed = 0;
  long deadline_misses = 0;  // cycles that started more than one period late
  double period_error_p50_us = 0, period_error_p99_us = 0, period_error_max_us = 0;
  double overhead_mean_us = 0, overhead_p99_us = 0;  // work per cycle, sleep excluded
  double max_following_error = 0;                    // [rad]
  double max_stop_deceleration = 0;  // [rad/s^2] of the set-points during the controlled stop
  double approach_duration = 0;      // [s], 0 when none
  bool realtime_scheduling = false, memory_locked = false;
  std::string realtime_note;
  bool observer_enabled = false;
  std::string observer_note;
  long frames_sent = 0, frames_received = 0, malformed_received = 0;
  std::string log_csv, candump_log;
};

class ArmExecutor {
 public:
  explicit ArmExecutor(ArmExecutorParameters parameters);
  // Never throws for run-time faults (they are the result); throws trajcal::Error only for bad
  // parameters / an unopenable bus, before anything is sent.
  ArmExecutorResult run(const ArmPlan& plan);
  // validate_arm_plan first; a refusal is returned as StopReason::PlanRejected (message naming
  // sample and joint; the log, if any, holds the reason and no rows) and nothing is sent.
  ArmExecutorResult run(const RawPlan& raw);
  const ArmExecutorParameters& parameters() const { return p_; }

 private:
  ArmExecutorParameters p_;
};

}  // namespace trajcal::can
