#pragma once
// PcrExecutor: runs a PCR reference (the planar parallel continuum robot's end-effector path,
// the format `trajcal pcr track --traj` takes) on the robot's ODRI micro-driver boards over CAN
// (hardware/odri_protocol.hpp), with the thesis's system controller: the commander state machine,
// the robot controller (differential CC, prismatic PID or the model-based one) and the per-motor
// current loops, exactly as the simulator runs them (PcrSystemController, planners/pcr_sim.hpp).
//
// Order of work, nothing is enabled before the reference passed (1):
//  1. validate_pcr_reference: at least two waypoints, finite coordinates, a finite waypoint
//     period >= the control period (a `t,x,y` file must be on a uniform period), every waypoint
//     solved by the CC inverse kinematics (solvers/pcr_cc_ik.hpp) within the max curvature and
//     every segment inside the workspace (checked at 10 points), no segment faster than
//     max_reference_speed (continuity). Refusals name FILE:LINE (or the waypoint index for an
//     in-memory reference) and the arm.
//  2. bring-up: OdriMaster::start on every board (enable system -> zero current -> send all ->
//     receive timeout -> enable motors -> both ready; board k uses the ids + k * 0x100); arm i is
//     motor i % 2 of board i / 2. The motors must start at home (arms straight, |q| <=
//     home_tolerance), else the run stops (StartNotHome) before any current flows.
//  3. the 1 kHz loop on absolute CLOCK_MONOTONIC deadlines (clock_nanosleep TIMER_ABSTIME,
//     SCHED_FIFO + mlockall tried, reported, never required). Per cycle: receive every pending
//     frame (to every board's master), read the tracker, tick the system controller (commander:
//     REFERENCE_STARTING -> HOLDING -> REFERENCE_TRACKING -> READY), set the current references,
//     OdriMaster::update (watchdog, board errors) and send. Monitors: the masters' feedback
//     watchdog and board error codes (the status comes at 1 Hz: a latched error is seen within
//     one status period), bus-off / transport errors, current saturation (a motor's command at
//     the current limit for longer than saturation_time), the commander's termination causes
//     (anything but TrackingFinished: stalled, tracker lost, ...), not reaching the reference's
//     start within start_timeout, the operator stop flag (the commander gets Terminate).
//     Any trigger (and the end of the reference) -> controlled stop: while the boards run and
//     the feedback is fresh, a brake phase (every motor's own loop in Velocity mode with target
//     0, until |v| < rest_speed or stop_timeout), then the current references ramp to zero at
//     current_ramp_rate, then the ODRI stop sequence (disable system, zero current). A faulted
//     board (the master has already sent its stop sequence) or a dead bus skip to the stop
//     sequence of every board.
//  4. every cycle is one row of DIR/execute.csv (preallocated, written atomically after the
//     loop): time, phase, commander state, motor mode, goal, tracker reading, true EE (sim),
//     per motor the current command, set points, measured current / position / velocity; the
//     header and the last line say why it stopped, the commander's transitions follow as
//     comments. Optional candump -L log.
//
// The end effector: the controllers need the tracker (the thesis's NDI Aurora). `tracker` in the
// parameters supplies it; on the simulated bus the simulated robot does
// (hardware/simulated_pcr.hpp: boards + the rod-model arms + a noisy 40 Hz tracker); on a real bus
// without one the EE is estimated from the encoders by the CC forward kinematics (said in the
// result's tracker_note).
//
// Bus "sim": the simulated robot on a private VirtualBus (or params.sim.bus), stepped from the
// loop itself after the host sent its frames, on simulated time (cycle * sample_period):
// deterministic, and paced at 1 kHz only when sim.paced.
#include <Eigen/Core>
#include <atomic>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "hardware/bus_budget.hpp"
#include "hardware/executor.hpp"  // CyclePacer, RealtimeOptions
#include "hardware/odri_protocol.hpp"
#include "hardware/virtual_bus.hpp"
#include "planners/pcr_reference.hpp"
#include "planners/pcr_sim.hpp"
#include "problems/pcr_model.hpp"

namespace trajcal::can {

// The end-effector measurement. read() is called once per cycle with the loop's time [s]; it
// returns None when no new sample arrived this cycle, Missing when the tracker reported an
// error, Valid with *ee [m, robot frame]. Must not block or allocate.
class PcrTracker {
 public:
  virtual ~PcrTracker() = default;
  virtual PcrTrackerReading read(double t, Eigen::Vector2d& ee) = 0;
};

// A reference with where its waypoints came from (for messages).
struct PcrExecutionReference {
  PcrReference reference;  // waypoints [m] and waypoint_period [s]
  std::string source;      // file path, or the thesis reference's name
  std::vector<int> lines;  // file line per waypoint (empty: not from a file)
};

// `name_or_path`: a thesis reference (circle, square, zigzag, hline, vline) or a CSV file with
// the columns x,y [m] (then `waypoint_period` [s] applies) or t,x,y (t [s] on a uniform grid:
// its step is the period). Throws trajcal::Error "FILE:LINE: ...".
PcrExecutionReference load_pcr_execution_reference(const std::string& name_or_path,
                                                   double waypoint_period);

struct PcrReferenceLimits {
  double control_period = 1e-3;       // [s]: the waypoint period must not be shorter
  double max_reference_speed = 0.30;  // [m/s] between consecutive waypoints (continuity)
};
// Throws trajcal::Error naming FILE:LINE (or the waypoint) and the arm. See the header comment.
void validate_pcr_reference(const PcrModel& model, const PcrExecutionReference& reference,
                            const PcrReferenceLimits& limits);

// Bus load of `boards` ODRI boards at `cycle_rate`: per board and cycle one current reference
// (8 bytes) out and the five feedback frames of "send all" (current, position, velocity, ADC,
// encoder index; 8 bytes each) in, plus the 1 Hz status averaged in; worst-case bit stuffing
// (can::frame_time_s) and the thresholds of BusBudgetInput (Ok <= 70 %, Refuse > 90 %). One
// board at 1 kHz on 1 Mbit/s is ~81 % (warn): the ODRI boards stream everything they can.
BusBudget pcr_bus_budget(int boards, int bitrate, double cycle_rate);

// Faults of the simulated robot, for tests (simulated time [s]; 1e300 = off).
struct PcrSimulatedFaults {
  int board = 0;                      // which board the board faults hit
  double drop_feedback_time = 1e300;  // the board goes silent
  double board_error_time = 1e300;    // the board latches `board_error`
  odri::ErrorCode board_error = odri::ErrorCode::Encoder1;
  double bus_off_time = 1e300;
  double malformed_from = 1e300;     // per cycle: one malformed 0x030 + one unknown id
  double tracker_lost_from = 1e300;  // the tracker reports Missing from then on
  double ee_blocked_from = 1e300;    // the EE is held in place (an obstacle) from then on
};

struct PcrSimulatedBusOptions {
  std::shared_ptr<VirtualBus> bus;    // null: a private bus
  bool paced = true;                  // false: as fast as possible (tests)
  PcrArmVector initial_motor_angles;  // [rad]; empty: home
  PcrSimulatedFaults faults;
};

struct PcrExecutorParameters {
  // Controller kind and gains, commander parameters, the simulated robot's plant (friction,
  // dead-band, rod options) and tracker (rate, noise, seed) — the same struct `pcr track` uses.
  // control.control_period is the executor's sample period.
  PcrSimParameters control;
  std::string bus = "sim";             // sim | virtual:NAME | socketcan:IFACE | slcan:DEV
  int bitrate = 1000000;               // [bit/s]
  double feedback_timeout = 0.02;      // [s] the masters' position-frame watchdog
  int board_receive_timeout_ms = 100;  // the boards' own CAN receive timeout (0x1E); 0: off
  double ready_timeout = 3.0;          // [s] start sequence -> both motors ready, per board
  double home_tolerance = 0.5;         // [rad] motors farther from 0 at bring-up: refused
  double max_reference_speed = 0.30;   // [m/s], see PcrReferenceLimits
  double saturation_time = 1.0;        // [s] at the current limit -> stop
  double rest_speed = 1.0;             // [rad/s] motor speed counted as at rest
  double stop_timeout = 2.0;           // [s] brake phase bound
  double current_ramp_rate = 10.0;     // [A/s] current references ramp to zero
  bool realtime = true;                // try SCHED_FIFO + mlockall (never fails)
  RealtimeOptions realtime_options;    // priority, CPU, spin, ... (CyclePacer, executor.hpp)
  std::string log_dir;                 // empty: no files
  bool candump = false;                // also write DIR/execute.candump.log
  const std::atomic<bool>* stop_flag = nullptr;  // operator stop (e.g. set by SIGINT)
  PcrTracker* tracker = nullptr;                 // not owned; null: see the header comment
  // Test hook, called at the end of every cycle with the cycle index (must not allocate).
  std::function<void(long cycle)> cycle_hook;
  PcrSimulatedBusOptions sim;
};

enum class PcrStopReason {
  Finished,  // the commander ended the reference with TrackingFinished
  PlanRejected,
  BringUpFailed,
  StartNotHome,
  StartTimeout,  // the reference's start not reached in control.start_timeout
  Commander,     // another termination cause of the commander (see commander_termination)
  FeedbackTimeout,
  BoardError,
  BusError,
  CurrentSaturation,
  InvalidCommand,  // a NaN current reference (refused by the master)
  OperatorStop,
  LogFull,
};
const char* pcr_stop_reason_name(PcrStopReason reason);  // "finished", "board-error", ...

struct PcrExecutorResult {
  PcrStopReason reason = PcrStopReason::Finished;
  std::string message;  // why, naming board / motor / cause
  // The boards' masters at the end ("stopped", "fault", "idle"), or, after bus-off / a
  // transport error, "unknown (bus off)" / "unknown (transport error)": the stop frames could
  // not be delivered, so the boards are NOT known to be stopped (their own CAN receive timeout
  // disables the motors). master_state keeps the masters' own view.
  std::string final_state;
  bool boards_state_known = true;
  std::string master_state;
  PcrCommanderState commander_state = PcrCommanderState::Ready;
  PcrTermination commander_termination = PcrTermination::None;  // last termination it reported
  PcrControllerKind controller = PcrControllerKind::PrismaticPid;
  long cycles = 0;
  long tracking_cycles = 0;  // cycles in REFERENCE_TRACKING
  // Paced loop timing with CyclePacer's definitions (hardware/executor.hpp; 0 when unpaced).
  long deadline_misses = 0;
  double period_error_p50_us = 0, period_error_p99_us = 0, period_error_max_us = 0;
  double overhead_mean_us = 0, overhead_p99_us = 0;  // host work per cycle (receive -> send,
  // log row), sleep and the simulated robot's step excluded
  double sim_step_mean_us = 0;      // the simulated robot's step (bus "sim")
  double spin_mean_us = 0;          // busy-wait per cycle (RealtimeOptions::spin)
  int pinned_cpu = -1;              // RealtimeOptions::cpu when granted
  double controller_update_us = 0;  // mean robot-controller update
  // Tracking (REFERENCE_TRACKING cycles): |EE - goal| with the true EE on the simulated bus,
  // the tracker reading otherwise.
  double tracking_rmse = 0, tracking_max_error = 0;  // [m]
  double max_current = 0;                            // [A] |command| over the run
  double stop_duration = 0;                          // [s] trigger -> stop sequence
  double rest_speed_at_disable = 0;                  // [rad/s] max |v| when disabled
  bool realtime_scheduling = false, memory_locked = false;
  std::string realtime_note, tracker_note;
  long frames_sent = 0, frames_received = 0, malformed_received = 0, unknown_received = 0;
  std::vector<PcrTransition> transitions;  // the commander's
  std::string log_csv, candump_log;
};

class PcrExecutor {
 public:
  // Throws trajcal::Error for bad parameters (naming the field).
  PcrExecutor(const PcrModel& model, PcrExecutorParameters parameters);
  // Validates first (validate_pcr_reference): a refusal is returned as PlanRejected (the log,
  // if any, holds the reason and no rows) and nothing is sent. Never throws for run-time
  // faults; throws trajcal::Error for an unopenable bus, before anything is sent.
  PcrExecutorResult run(const PcrExecutionReference& reference);
  const PcrExecutorParameters& parameters() const { return p_; }

 private:
  const PcrModel& model_;
  PcrExecutorParameters p_;
};

}  // namespace trajcal::can
