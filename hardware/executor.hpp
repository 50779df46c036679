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
//     gone, the executor waits for standstill (bounded) and disables. When the bus is gone those
//     commands never reach the drives: the result then says the drives' state is unknown
//     (final_state "unknown (bus off)", drives_state_known = false), never "stopped".
//  4. every cycle is one row of the log (preallocated before the loop, written after it with
//     write_file_atomically): t, phase, command, measured position / velocity, statusword,
//     power state, following error, observer residual, measured motor current [A] and joint
//     torque [N m] (0 without torque feedback), period error. Header comment lines give the
//     stop reason, the final and master state, the observer and its torque source (and, for a
//     collision, joint, residual, threshold and time), so the log always says why it stopped.
//     Optional candump -L log of all traffic seen by the host.
//
// Collision observer (with an inertial model; chain order = joint order): the first-order
// generalized-momentum observer of solvers/momentum_observer.hpp (the one `trajcal observe`
// runs; gain observer_gain), updated every streaming cycle with the measured q, q' and a joint
// torque tau; |r_i| > observer_threshold[i] stops (StopReason::Collision, naming the joint with
// the largest |r_i| / threshold_i). Where tau comes from (result.observer_torque, the log):
//  * "measured" (torque_feedback, the default): each drive's torque actual 0x6077 from TPDO2,
//    i.e. its k_t times the measured motor current, times the gear ratio (hardware/cia402.hpp).
//    P' = tau + tau_ext - tau_f + C^T q' - G holds for the real arm, so r estimates the real
//    external torque per joint (friction compensation with the model's friction). What the
//    model lacks (the motors' reflected rotor inertia J_m G^2, the drives' friction) stays in
//    r as an offset of the size of the motor's inertial and friction torque: calibrate the
//    thresholds on a collision-free run (|mean| + 5 sigma per joint, as observe does).
//  * "model" (fallback when torque_feedback is off): CSP carries no torque, so tau is ESTIMATED
//    as inverse_dynamics(q_meas, qd_meas, qdd_cmd), the torque the drives need to follow the
//    commanded acceleration (friction compensation off: that estimate has no friction either);
//    r then sees D (qdd_true - qdd_cmd) + tau_ext - friction: only what disturbs the motion.
// Without a model (no inertials) the observer is disabled and the result says so.
//
// Bus "sim": one SimulatedCia402Drive per joint on a private VirtualBus (or params.sim.bus),
// stepped from the executor loop itself (same thread, after the host sent its frames): the
// drives read the frames of cycle k and answer with the TPDOs the host reads in cycle k + 1.
// With an arm model (sim.arm_model, else the observer model) the drives carry that arm, in a
// simplified way: each drive's load inertia is the link inertia D_ii(q0) at the start, and every
// cycle each drive gets, as external torque input, -(C(q, q') q' + G(q))_i of the true simulated
// state (gravity and the velocity-product torques, held over the cycle). The off-diagonal
// inertia D_ij q''_j and the change of D_ii with q are NOT simulated: coupled explicitly with a
// cycle of delay they make medarm's arm unstable (its link inertias dwarf the reflected rotor
// inertia). The observer, which uses the full D(q), sees that as a model error proportional to
// the acceleration, covered by calibrated thresholds. The drives have holding brakes (a
// disabled joint does not fall). Without a model: independent joints with sim.load_inertia.
// Deterministic; the master runs on simulated time (cycle * sample_period) so the result does
// not depend on wall-clock jitter; the loop is still paced at 1 kHz unless sim.paced = false.
#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "hardware/candump_log.hpp"
#include "hardware/cia402.hpp"
#include "hardware/simulated_drives.hpp"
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
  // Collision: a real external torque on the joint's simulated drive (joint side, the torque
  // the environment applies; positive pushes towards positive positions) from collision_time
  // for collision_duration (SimulatedCia402Drive::apply_external_torque): the drive's loop
  // fights it (following error, current), the observer sees it through the measured torque.
  int collision_joint = -1;
  double collision_time = 1e300;
  double collision_torque = 20.0;     // [N m]
  double collision_duration = 1e300;  // [s]
};

struct SimulatedBusOptions {
  std::vector<double> initial_positions;  // [rad] per joint; empty: the plan's first sample
  double load_inertia = 0.05;             // [kg m^2] per joint at the gearbox output
  bool paced = true;                      // false: as fast as possible (tests)
  std::shared_ptr<VirtualBus> bus;        // null: a private bus
  SimulatedFaults faults;
  // The arm the drives carry (see the header); null: the observer model, if any.
  std::shared_ptr<const RigidBodyModel> arm_model;
  bool carry_arm = true;  // false: independent joints even with a model
  PcrMotorParameters motor = SimulatedCia402Drive::default_motor();  // every joint
};

// --- pacing of the 1 kHz loops ---------------------------------------------------------------
// CyclePacer paces ArmExecutor, PcrExecutor and the bare clock_nanosleep baseline of
// benches/bench_executor.cpp with the same code, so their figures mean the same thing:
//  * period error of a cycle: the moment the cycle's work can begin (after the sleep on the
//    absolute CLOCK_MONOTONIC deadline, TIMER_ABSTIME, and the optional spin) minus that
//    deadline. It is taken BEFORE any work of the cycle: what the cycle does (the receive, the
//    monitors, the simulated drives) only shows in it when it pushes a later cycle's start past
//    that cycle's deadline.
//  * deadline miss: the cycle ended (frames sent, simulated drives stepped, log row written)
//    after the next cycle's deadline, i.e. period error + cycle time > period; for a loop that
//    does nothing this is "woke more than one period late". Late cycles are not skipped: the
//    deadlines stay on the absolute grid and the loop catches up, so a stall of d seconds counts
//    about d / period misses.
//  * work: cycle start -> end, minus what the caller excludes (the simulated plant's step).
// Unpaced (tests on simulated time): no sleep, period error 0, no misses; work still measured.
struct RealtimeOptions {
  int priority = 80;        // SCHED_FIFO priority, 1..99
  int cpu = -1;             // >= 0: pin the loop's thread to this CPU for the run
  double spin = 0.0;        // [s] sleep until deadline - spin, then busy-wait to the deadline:
                            // hides wake-up latencies shorter than spin, costs about
                            // (spin - wake-up latency) / period of one core; 0: off
  bool lock_memory = true;  // mlockall(MCL_CURRENT | MCL_FUTURE): no page faults in the loop
  long prefault_stack = 256 * 1024;  // [bytes] of stack touched before the loop
};

struct CycleTiming {
  long cycles = 0;  // paced cycles recorded
  long deadline_misses = 0;
  double period_error_p50_us = 0, period_error_p99_us = 0, period_error_max_us = 0;
  double period_error_mean_us = 0;
  double work_mean_us = 0, work_p99_us = 0, work_max_us = 0;
  double spin_mean_us = 0;  // busy-wait per cycle (CPU the spin costs)
};
// p50 / p99 / max / mean of a sample (p99: the ceil(0.99 n)-th smallest). Allocates.
struct Percentiles {
  double p50 = 0, p99 = 0, max = 0, mean = 0;
};
Percentiles percentiles(std::vector<float> values);

class CyclePacer {
 public:
  // realtime = false: only the timer slack (1 ns) is set. Otherwise SCHED_FIFO at
  // options.priority, the CPU affinity and mlockall are tried (never required; what was not
  // granted is in note()), and the stack is prefaulted. capacity: cycles recorded (storage
  // allocated and touched here; cycles beyond are counted in misses but not in percentiles).
  // Everything is restored by the destructor. Throws trajcal::Error for bad options.
  CyclePacer(double period, bool realtime, const RealtimeOptions& options, long capacity);
  ~CyclePacer();
  CyclePacer(const CyclePacer&) = delete;
  CyclePacer& operator=(const CyclePacer&) = delete;

  bool realtime_scheduling() const { return fifo_; }
  bool memory_locked() const { return locked_; }
  int pinned_cpu() const { return pinned_cpu_; }     // -1: not pinned
  const std::string& note() const { return note_; }  // empty: everything requested granted

  void start(double first_deadline);  // [s] CLOCK_MONOTONIC
  // Waits for the current cycle's deadline (paced) and returns the cycle's start [s,
  // CLOCK_MONOTONIC]. Does not allocate.
  double wait(bool paced = true);
  double lateness() const { return late_; }  // [s] period error of the current cycle
  // Ends the current cycle; returns its work [s] (start -> now minus `excluded` s). Does not
  // allocate.
  double end_cycle(double excluded = 0.0);
  CycleTiming timing() const;  // allocates (sorts copies): after the loop

 private:
  long long period_ns_, spin_ns_;
  long long deadline_ns_ = 0, start_ns_ = 0;
  bool paced_ = true;
  double late_ = 0.0;
  bool fifo_ = false, locked_ = false, slack_set_ = false;
  int pinned_cpu_ = -1;
  int old_policy_ = 0, old_priority_ = 0;
  unsigned long old_slack_ = 0;
  std::vector<unsigned char> old_affinity_;  // cpu_set_t bytes
  std::string note_;
  std::vector<float> late_us_, work_us_;
  long misses_ = 0;
  double spin_sum_us_ = 0.0;
};

// Sends frames[0..count) on the transport, writing each one sent to `candump` (if any) at
// time t [s]; a full queue (WouldBlock) drops the frame. Returns Ok, or the first failure
// (BusOff, Closed, Error) — the rest are still tried. Allocation-free.
TransportStatus send_frames(Transport& transport, const Frame* frames, int count,
                            CandumpWriter* candump, double t);

// Copies what the pacer got from the system (SCHED_FIFO, mlockall, CPU, note) into an executor
// result (ArmExecutorResult, PcrExecutorResult).
template <typename Result>
void record_realtime_state(const CyclePacer& pacer, Result& result) {
  result.realtime_scheduling = pacer.realtime_scheduling();
  result.memory_locked = pacer.memory_locked();
  result.pinned_cpu = pacer.pinned_cpu();
  result.realtime_note = pacer.note();
}
// Copies the loop's timing into an executor result (ArmExecutorResult, PcrExecutorResult: the
// same field names); the simulated plant's step is given apart (sim_step_mean_us).
template <typename Result>
void record_loop_timing(const CycleTiming& timing, double sim_step_mean_us, Result& result) {
  result.deadline_misses = timing.deadline_misses;
  result.period_error_p50_us = timing.period_error_p50_us;
  result.period_error_p99_us = timing.period_error_p99_us;
  result.period_error_max_us = timing.period_error_max_us;
  result.overhead_mean_us = timing.work_mean_us;
  result.overhead_p99_us = timing.work_p99_us;
  result.spin_mean_us = timing.spin_mean_us;
  result.sim_step_mean_us = sim_step_mean_us;
}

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
  RealtimeOptions realtime_options;       // priority, CPU, spin, ... (see CyclePacer)
  std::string log_dir;                    // empty: no files
  bool candump = false;                   // also write DIR/execute.candump.log
  // Map current / torque actual into TPDO2 (the bus budget counts 4 more bytes per node) and
  // feed the measured joint torque to the observer; false: 4-byte TPDO2, model torque.
  bool torque_feedback = true;
  std::vector<double> gear_ratios;  // per joint (motor / joint revolutions); empty: read 0x6091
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
  std::string message;  // why, naming joint / sample
  // What is known of the drives at the end: the master's state ("stopped", "idle", ...), or,
  // after bus-off / a transport error, "unknown (bus off)" / "unknown (transport error)": the
  // disable commands could not be delivered, so the drives are NOT known to be stopped (they
  // hold their last set-point until their own heartbeat / SYNC supervision acts).
  std::string final_state;
  bool drives_state_known = true;  // false after bus-off / transport error
  std::string master_state;        // the master's own view, always (e.g. "stopped")
  double stop_time = -1.0;         // [s] after the start (simulated on sim) when the stop triggered
  int stop_joint = -1;             // the joint the trigger names, -1 for none
  double stop_value = 0.0;         // following error [rad] / residual [N m] of the trigger
  long cycles = 0;                 // executed (= log rows)
  long plan_samples_streamed = 0;
  // Paced loop timing, CyclePacer's definitions (0 when unpaced): a miss is a cycle that ended
  // after the next cycle's deadline; period error = cycle start (before any work) - deadline.
  long deadline_misses = 0;
  double period_error_p50_us = 0, period_error_p99_us = 0, period_error_max_us = 0;
  // Host work per cycle (receive -> monitors -> set-points -> send, log row): sleep and the
  // simulated drives' step excluded; the step is sim_step_mean_us (bus "sim" only).
  double overhead_mean_us = 0, overhead_p99_us = 0;
  double sim_step_mean_us = 0;
  double spin_mean_us = 0;           // busy-wait per cycle (RealtimeOptions::spin)
  int pinned_cpu = -1;               // RealtimeOptions::cpu when granted
  double max_following_error = 0;    // [rad]
  double max_stop_deceleration = 0;  // [rad/s^2] of the set-points during the controlled stop
  double approach_duration = 0;      // [s], 0 when none
  bool realtime_scheduling = false, memory_locked = false;
  std::string realtime_note;
  bool observer_enabled = false;
  std::string observer_note;
  std::string observer_torque;             // "measured", "model", "" (observer disabled)
  std::vector<double> observer_threshold;  // [N m] per joint, as used
  double max_observer_ratio = 0.0;         // max over streaming of |r_i| / threshold_i
  // Bus "sim": each simulated drive's power state at the end (what the drives really did).
  std::vector<std::string> sim_drive_states;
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
