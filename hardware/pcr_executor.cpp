#include "hardware/pcr_executor.hpp"

#include <time.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <optional>

#include "hardware/can_transport.hpp"
#include "hardware/candump_log.hpp"
#include "hardware/executor.hpp"
#include "hardware/simulated_pcr.hpp"
#include "problems/error.hpp"
#include "problems/text_files.hpp"
#include "problems/waypoints_csv.hpp"
#include "solvers/pcr_cc_ik.hpp"

namespace trajcal::can {

const char* pcr_stop_reason_name(PcrStopReason reason) {
  switch (reason) {
    case PcrStopReason::Finished: return "finished";
    case PcrStopReason::PlanRejected: return "plan-rejected";
    case PcrStopReason::BringUpFailed: return "bring-up-failed";
    case PcrStopReason::StartNotHome: return "start-not-home";
    case PcrStopReason::StartTimeout: return "start-timeout";
    case PcrStopReason::Commander: return "commander";
    case PcrStopReason::FeedbackTimeout: return "feedback-timeout";
    case PcrStopReason::BoardError: return "board-error";
    case PcrStopReason::BusError: return "bus-error";
    case PcrStopReason::CurrentSaturation: return "current-saturation";
    case PcrStopReason::InvalidCommand: return "invalid-command";
    case PcrStopReason::OperatorStop: return "operator-stop";
    case PcrStopReason::LogFull: return "log-full";
  }
  return "unknown";
}

namespace {

std::string fmt(double v, int precision = 6) {
  char b[40];
  std::snprintf(b, sizeof b, "%.*g", precision, v);
  return b;
}

std::string point(const Eigen::Vector2d& p) {
  char b[64];
  std::snprintf(b, sizeof b, "(%.4f, %.4f)", p.x(), p.y());
  return b;
}

}  // namespace

// --- reference loading and validation ----------------------------------------------------------

PcrExecutionReference load_pcr_execution_reference(const std::string& name_or_path,
                                                   double waypoint_period) {
  PcrExecutionReference out;
  out.source = name_or_path;
  const bool is_file =
      name_or_path.find('/') != std::string::npos || name_or_path.find(".csv") != std::string::npos;
  if (!is_file) {
    out.reference = make_pcr_reference(parse_pcr_reference(name_or_path));
    out.reference.waypoint_period = waypoint_period;
    return out;
  }
  const WaypointTable table = load_waypoints_csv(name_or_path);  // NaN, ragged rows: FILE:LINE
  const std::vector<std::string>& axes = table.axis_names;
  int x = -1, y = -1, t = -1;
  for (int a = 0; a < static_cast<int>(axes.size()); ++a) {
    if (axes[a] == "x") x = a;
    if (axes[a] == "y") y = a;
    if (axes[a] == "t") t = a;
  }
  if (x < 0 || y < 0 || static_cast<int>(axes.size()) != (t >= 0 ? 3 : 2))
    throw Error(name_or_path +
                ": a PCR reference needs the columns x,y (metres, robot frame), "
                "optionally t (seconds, uniform)");
  out.reference.name = name_or_path;
  out.lines = table.lines;
  for (int k = 0; k < table.points.cols(); ++k)
    out.reference.waypoints.emplace_back(table.points(x, k), table.points(y, k));
  out.reference.waypoint_period = waypoint_period;
  if (t >= 0) {
    const int n = static_cast<int>(table.points.cols());
    const double period = table.points(t, 1) - table.points(t, 0);
    const std::string at = name_or_path + ":";
    if (!(period > 0))
      throw Error(at + std::to_string(table.lines[1]) + ": time does not increase (t = " +
                  fmt(table.points(t, 1)) + " s after " + fmt(table.points(t, 0)) + " s)");
    for (int k = 1; k < n; ++k) {
      const double step = table.points(t, k) - table.points(t, k - 1);
      if (std::abs(step - period) > 1e-6 * period + 1e-9)
        throw Error(at + std::to_string(table.lines[k]) + ": time step " + fmt(step) +
                    " s differs from the first one, " + fmt(period) +
                    " s (a PCR reference is on a uniform waypoint period)");
    }
    out.reference.waypoint_period = period;
  }
  return out;
}

void validate_pcr_reference(const PcrModel& model, const PcrExecutionReference& r,
                            const PcrReferenceLimits& limits) {
  const PcrReference& ref = r.reference;
  const auto where = [&](std::size_t k) {
    if (k < r.lines.size()) return r.source + ":" + std::to_string(r.lines[k]) + ": waypoint";
    return "reference '" + (r.source.empty() ? ref.name : r.source) + "': waypoint " +
           std::to_string(k);
  };
  const std::string name = r.source.empty() ? ref.name : r.source;
  if (ref.waypoints.size() < 2)
    throw Error("reference '" + name + "': needs at least two waypoints, has " +
                std::to_string(ref.waypoints.size()));
  const double period = ref.waypoint_period;
  if (!std::isfinite(period) || !(period >= limits.control_period * (1 - 1e-9)))
    throw Error("reference '" + name + "': waypoint period " + fmt(period) +
                " s must be finite and >= the control period " + fmt(limits.control_period) + " s");
  for (std::size_t k = 0; k < ref.waypoints.size(); ++k) {
    const Eigen::Vector2d& p = ref.waypoints[k];
    if (!p.allFinite()) throw Error(where(k) + " " + point(p) + ": coordinate is not finite");
    const PcrIkResult ik = solve_pcr_cc_ik(model, p);
    if (!ik.success())
      throw Error(where(k) + " " + point(p) + " is unreachable (CC inverse kinematics " +
                  to_string(ik.status) + "): " + ik.message);
    for (int i = 0; i < ik.kappa.size(); ++i)
      if (std::abs(ik.kappa[i]) > model.params().max_curvature * (1 + 1e-9))
        throw Error(where(k) + " " + point(p) + ": arm " + std::to_string(i) + " would bend to " +
                    fmt(ik.kappa[i]) + " 1/m, beyond the max curvature " +
                    fmt(model.params().max_curvature) + " 1/m");
    if (k == 0) continue;
    const Eigen::Vector2d& a = ref.waypoints[k - 1];
    const double speed = (p - a).norm() / period;
    if (speed > limits.max_reference_speed)
      throw Error(where(k) + " " + point(p) + ": " + fmt((p - a).norm()) + " m from the previous " +
                  "waypoint in " + fmt(period) + " s = " + fmt(speed) + " m/s, faster than " +
                  fmt(limits.max_reference_speed) + " m/s (discontinuous reference)");
    for (int s = 1; s < 10; ++s) {  // the workspace is not convex: check the segment too
      const Eigen::Vector2d q = a + (p - a) * (s / 10.0);
      int arm = -1;
      const PcrReach reach = model.reach_all(q, &arm);
      if (reach != PcrReach::Ok)
        throw Error(where(k) + " " + point(p) + ": the segment from the previous waypoint leaves " +
                    "the workspace at " + point(q) + " (arm " + std::to_string(arm) + ": " +
                    to_string(reach) + ")");
    }
  }
}

BusBudget pcr_bus_budget(int boards, int bitrate, double cycle_rate) {
  if (boards < 1 || bitrate <= 0 || !(cycle_rate > 0))
    throw Error("pcr bus budget: boards, bit rate and cycle rate must be > 0");
  const BusBudgetInput thresholds;
  Frame eight;
  eight.id = 0x7FF;
  eight.size = 8;
  Frame status = eight;
  status.size = 1;
  BusBudget b;
  b.cycle_period_s = 1.0 / cycle_rate;
  const double statuses = boards * b.cycle_period_s / 1.0;  // 1 Hz per board
  b.frames_per_cycle_tx = boards;
  b.frames_per_cycle_rx = 5.0 * boards + statuses;
  b.bits_per_cycle = 6.0 * boards * frame_bits(eight, true) + statuses * frame_bits(status, true);
  b.bus_time_per_cycle_s =
      6.0 * boards * frame_time_s(eight, bitrate) + statuses * frame_time_s(status, bitrate);
  b.load = b.bus_time_per_cycle_s / b.cycle_period_s;
  b.verdict = b.load > thresholds.refuse_load ? BusBudget::Verdict::Refuse
              : b.load > thresholds.warn_load ? BusBudget::Verdict::Warn
                                              : BusBudget::Verdict::Ok;
  char text[256];
  std::snprintf(text, sizeof text,
                "bus load %.1f %% (%d ODRI board%s at %d bit/s, %.0f Hz: %.1f + %.1f frames, %.0f "
                "bits per %.3g ms cycle): %s",
                100.0 * b.load, boards, boards == 1 ? "" : "s", bitrate, cycle_rate,
                b.frames_per_cycle_tx, b.frames_per_cycle_rx, b.bits_per_cycle,
                1e3 * b.cycle_period_s,
                b.verdict == BusBudget::Verdict::Ok     ? "ok"
                : b.verdict == BusBudget::Verdict::Warn ? "warning: above 70 %, little headroom"
                                                        : "refused: above 90 %, the cycle cannot "
                                                          "be kept");
  b.message = text;
  return b;
}

// --- the executor ------------------------------------------------------------------------------

namespace {

enum class Phase { BringUp, Run, Brake, Ramp, Disable };
const char* phase_name(int phase) {
  static const char* names[] = {"bring-up", "run", "brake", "ramp", "disable"};
  return phase >= 0 && phase < 5 ? names[phase] : "?";
}
const char* reading_name(int reading) {
  static const char* names[] = {"none", "valid", "missing"};
  return reading >= 0 && reading < 3 ? names[reading] : "?";
}

// The end effector from the encoders (CC forward kinematics), for buses without a tracker.
class EncoderTracker : public PcrTracker {
 public:
  EncoderTracker(const PcrModel& model, const PcrArmVector* motor_angles)
      : model_(model), motor_angles_(motor_angles) {}
  PcrTrackerReading read(double, Eigen::Vector2d& ee) override {
    return model_.forward_from_motor(*motor_angles_, &ee) == PcrFkStatus::Ok
               ? PcrTrackerReading::Valid
               : PcrTrackerReading::Missing;
  }

 private:
  const PcrModel& model_;
  const PcrArmVector* motor_angles_;
};

// Log columns: fixed, then per motor.
// t, phase, commander state, motor mode, goal x/y, tracker reading, tracker x/y, true EE x/y
// (11), then kMotorColumns per motor, then board error codes, lateness, work (3).
constexpr int kFixedColumns = 14;
constexpr int kMotorColumns = 6;  // cmd, sp_pos, sp_vel, current, position, velocity

}  // namespace

PcrExecutor::PcrExecutor(const PcrModel& model, PcrExecutorParameters parameters)
    : model_(model), p_(std::move(parameters)) {
  const double dt = p_.control.control_period;
  if (!(dt > 0) || !std::isfinite(dt)) throw Error("pcr executor: control_period must be > 0");
  if (model_.num_arms() < 1 || model_.num_arms() > 2 * odri::kMaxBoards)
    throw Error("pcr executor: " + std::to_string(model_.num_arms()) + " arms do not fit on " +
                std::to_string(odri::kMaxBoards) + " ODRI boards");
  if (!(p_.feedback_timeout > 0)) throw Error("pcr executor: feedback_timeout must be > 0");
  if (p_.board_receive_timeout_ms < 0)
    throw Error("pcr executor: board_receive_timeout_ms must be >= 0");
  if (!(p_.ready_timeout > 0)) throw Error("pcr executor: ready_timeout must be > 0");
  if (!(p_.home_tolerance > 0)) throw Error("pcr executor: home_tolerance must be > 0");
  if (!(p_.max_reference_speed > 0)) throw Error("pcr executor: max_reference_speed must be > 0");
  if (!(p_.saturation_time > 0)) throw Error("pcr executor: saturation_time must be > 0");
  if (!(p_.rest_speed > 0)) throw Error("pcr executor: rest_speed must be > 0");
  if (!(p_.stop_timeout > 0)) throw Error("pcr executor: stop_timeout must be > 0");
  if (!(p_.current_ramp_rate > 0)) throw Error("pcr executor: current_ramp_rate must be > 0");
  if (!(p_.control.start_timeout > 0)) throw Error("pcr executor: start_timeout must be > 0");
  p_.control.motor_control.current_limit =
      std::min(p_.control.motor_control.current_limit, p_.control.plant.motor.current_limit);
}

PcrExecutorResult PcrExecutor::run(const PcrExecutionReference& reference) {
  const int n = model_.num_arms();
  const int boards = (n + 1) / 2;
  const double dt = p_.control.control_period;
  const bool sim = p_.bus == "sim";
  PcrExecutorResult result;
  result.controller = p_.control.controller;
  std::filesystem::path log_dir;
  if (!p_.log_dir.empty()) {
    std::filesystem::create_directories(p_.log_dir);
    log_dir = p_.log_dir;
    result.log_csv = (log_dir / "execute.csv").string();
  }

  // --- 1. validation, before anything is opened or sent ----------------------------------------
  try {
    PcrReferenceLimits limits;
    limits.control_period = dt;
    limits.max_reference_speed = p_.max_reference_speed;
    validate_pcr_reference(model_, reference, limits);
  } catch (const Error& e) {
    result.reason = PcrStopReason::PlanRejected;
    result.message = e.what();
    result.final_state = odri_master_state_name(OdriMasterState::Idle);
    if (!result.log_csv.empty())
      write_file_atomically(result.log_csv, "# trajcal execute log (pcr)\n# stop_reason: " +
                                                std::string(pcr_stop_reason_name(result.reason)) +
                                                "\n# message: " + result.message +
                                                "\n# cycles: 0\n# end: plan-rejected\n");
    return result;
  }
  const PcrReference& ref = reference.reference;

  // --- bus, boards' masters, simulated robot ---------------------------------------------------
  std::shared_ptr<VirtualBus> bus;
  std::unique_ptr<Transport> transport;
  std::unique_ptr<SimulatedPcrRobot> robot;
  if (sim) {
    bus = p_.sim.bus;
    if (!bus) {
      VirtualBus::Options options;
      options.bitrate = p_.bitrate;
      bus = std::make_shared<VirtualBus>("pcr-exec-sim", options);
    }
    transport = bus->open_endpoint("host");
    robot = std::make_unique<SimulatedPcrRobot>(model_, p_.control, p_.sim, *bus);
  } else {
    transport = open_transport(p_.bus, p_.bitrate);
  }
  std::vector<OdriMaster> masters;
  masters.reserve(boards);
  for (int k = 0; k < boards; ++k) {
    OdriMasterConfig c;
    c.id_offset = odri::board_id_offset(k);
    c.ready_timeout = p_.ready_timeout;
    c.feedback_timeout = p_.feedback_timeout;
    c.board_receive_timeout_ms = p_.board_receive_timeout_ms;
    c.current_limit = p_.control.motor_control.current_limit;
    masters.emplace_back(c);
  }
  PcrArmVector motor_angles = PcrArmVector::Zero(n), motor_velocity = PcrArmVector::Zero(n);
  PcrArmVector measured_current = PcrArmVector::Zero(n);
  EncoderTracker encoder_tracker(model_, &motor_angles);
  PcrTracker* tracker = p_.tracker;
  if (sim && !tracker) {
    tracker = robot.get();
    result.tracker_note = "simulated tracker: " + fmt(p_.control.tracker.rate) + " Hz, noise " +
                          fmt(p_.control.tracker.noise * 1e3) + " mm";
  } else if (!tracker) {
    tracker = &encoder_tracker;
    result.tracker_note =
        "no tracker: end effector estimated from the encoders (CC forward kinematics)";
  } else {
    result.tracker_note = "external tracker";
  }
  PcrSystemController system(model_, p_.control);
  std::vector<PcrMotorController> brake;
  for (int i = 0; i < n; ++i) brake.emplace_back(p_.control.motor_control);

  // --- logs, preallocated ---------------------------------------------------------------------
  std::optional<CandumpWriter> candump;
  if (!log_dir.empty() && p_.candump) {
    result.candump_log = (log_dir / "execute.candump.log").string();
    candump.emplace(result.candump_log, sim ? "vcan0" : "can0");
  }
  const double run_bound =
      p_.control.start_timeout + p_.control.commander.hold_period + ref.duration() + 2.0;
  const double bring_up_bound = p_.ready_timeout + 0.5;
  const double stop_bound =
      p_.stop_timeout + p_.control.motor_control.current_limit / p_.current_ramp_rate + 0.5;
  const long capacity = static_cast<long>((bring_up_bound + run_bound + stop_bound) / dt) + 100;
  const int cols = kFixedColumns + kMotorColumns * n;
  std::vector<double> log;
  // Touched here (resize, then clear keeps the capacity): the rows never fault a page in, even
  // when mlockall is not granted.
  log.resize(static_cast<std::size_t>(capacity) * cols);
  log.clear();

  // --- real-time (CyclePacer, hardware/executor.hpp: the arm executor's pacing and figures) ---
  std::optional<CyclePacer> pacer_storage;
  pacer_storage.emplace(dt, p_.realtime, p_.realtime_options, capacity);
  CyclePacer& pacer = *pacer_storage;
  record_realtime_state(pacer, result);

  // --- loop state (all sized here) ------------------------------------------------------------
  Phase phase = Phase::BringUp;
  PcrStopReason reason = PcrStopReason::Finished;
  const char* reason_text = nullptr;
  int reason_index = -1;  // board or motor, see the message composition
  double reason_value = 0.0;
  bool stopping = false, bus_failed = false, bus_off_seen = false;
  bool first_run_tick = true;
  double run_start = 0.0, track_start = -1.0, phase_start = 0.0, trigger_time = 0.0;
  long rest_cycles = 0, disable_cycles = 0;
  std::vector<long> saturated_cycles(n, 0);
  const long saturation_limit = std::max(1L, std::lround(p_.saturation_time / dt));
  PcrArmVector current_cmd = PcrArmVector::Zero(n);
  Eigen::Vector2d tracker_ee = model_.home(), goal = ref.at(0.0);
  double error_sum_sq = 0.0;
  std::vector<long> not_for_us_before(boards, 0);
  Frame out[64];
  PcrCommanderInput in;
  in.joint_goal = PcrArmVector::Zero(n);

  const auto trigger = [&](PcrStopReason r, const char* text, int index, double value) {
    if (stopping) return;
    stopping = true;
    reason = r;
    reason_text = text;
    reason_index = index;
    reason_value = value;
  };
  const auto any_master = [&](OdriMasterState s) {
    for (const OdriMaster& m : masters)
      if (m.state() == s) return true;
    return false;
  };
  const auto all_masters = [&](OdriMasterState s) {
    for (const OdriMaster& m : masters)
      if (m.state() != s) return false;
    return true;
  };
  const auto send_currents = [&](const PcrArmVector& currents) {
    for (int k = 0; k < boards; ++k) {
      const double m1 = currents[2 * k], m2 = 2 * k + 1 < n ? currents[2 * k + 1] : 0.0;
      if (masters[k].state() == OdriMasterState::Running) masters[k].set_current_reference(m1, m2);
    }
  };
  const auto stop_all = [&]() {
    for (OdriMaster& m : masters)
      if (m.state() == OdriMasterState::Starting || m.state() == OdriMasterState::Running) m.stop();
  };

  pacer.start(monotonic_time_s() + 2 * dt);
  const bool paced = p_.sim.paced || !sim;
  double robot_step_sum = 0.0;
  long cycle = 0;
  bool done = false;
  const double t_begin = sim ? 0.0 : monotonic_time_s();
  for (OdriMaster& m : masters) m.start(t_begin);
  while (!done) {
    const double woke = pacer.wait(paced);  // period error: taken here, before any work
    const double t = sim ? cycle * dt : woke;

    // Receive: every frame to every board's master; a frame no master takes is unknown.
    Frame frame;
    TransportStatus rs;
    while ((rs = transport->receive(frame, 0.0)) == TransportStatus::Ok) {
      int not_ours = 0;
      for (int k = 0; k < boards; ++k) {
        const long before = masters[k].counters().not_for_us;
        masters[k].on_frame(frame);
        not_ours += masters[k].counters().not_for_us > before ? 1 : 0;
      }
      if (not_ours == boards) ++result.unknown_received;
      if (candump) candump->write(frame, static_cast<std::int64_t>(std::llround(t * 1e6)));
    }
    if (rs == TransportStatus::BusOff || rs == TransportStatus::Closed ||
        rs == TransportStatus::Error) {
      bus_failed = true;
      bus_off_seen = bus_off_seen || rs == TransportStatus::BusOff;
      trigger(PcrStopReason::BusError,
              rs == TransportStatus::BusOff ? "bus-off" : "transport error", -1, 0);
    }
    const bool operator_stop = p_.stop_flag && p_.stop_flag->load(std::memory_order_relaxed);
    if (operator_stop) trigger(PcrStopReason::OperatorStop, "operator stop", -1, 0);

    // Feedback, and the masters' faults (watchdog, board error codes).
    for (int i = 0; i < n; ++i) {
      const OdriFeedback& fb = masters[i / 2].feedback();
      motor_angles[i] = fb.position[i % 2];
      motor_velocity[i] = fb.velocity[i % 2];
      measured_current[i] = fb.current[i % 2];
    }
    bool master_fault = false;
    for (int k = 0; k < boards; ++k) {
      if (masters[k].state() != OdriMasterState::Fault) continue;
      master_fault = true;
      switch (masters[k].fault()) {
        case OdriFault::FeedbackTimeout:
          trigger(PcrStopReason::FeedbackTimeout, "feedback timeout", k, 0);
          break;
        case OdriFault::BoardError:
        case OdriFault::SystemDisabled:
          trigger(PcrStopReason::BoardError, "board error", k, 0);
          break;
        case OdriFault::InvalidCommand:
          trigger(PcrStopReason::InvalidCommand, "invalid current reference", k, 0);
          break;
        default: trigger(PcrStopReason::BringUpFailed, "bring-up failed", k, 0); break;
      }
    }

    // Tracker.
    in.tracker = phase == Phase::BringUp ? PcrTrackerReading::None : tracker->read(t, tracker_ee);
    const int reading = static_cast<int>(in.tracker);

    // Phases.
    if (phase == Phase::BringUp) {
      if (all_masters(OdriMasterState::Running)) {
        double far = 0.0;
        int far_motor = 0;
        for (int i = 0; i < n; ++i)
          if (std::abs(motor_angles[i]) > far) far = std::abs(motor_angles[i]), far_motor = i;
        if (far > p_.home_tolerance) {
          trigger(PcrStopReason::StartNotHome, "motor not at home", far_motor,
                  motor_angles[far_motor]);
        } else if (!stopping) {
          phase = Phase::Run;
          run_start = t;
        }
      }
      if (stopping) {
        stop_all();
        phase = Phase::Disable;
        phase_start = trigger_time = t;
      }
    } else if (phase == Phase::Run) {
      const double local = t - run_start;
      const bool tracking = track_start >= 0.0;
      const double ref_time = tracking ? local - track_start : 0.0;
      goal = ref.at(ref_time);
      in.time = local;
      in.ee = tracker_ee;
      in.goal = goal;
      in.motor_angles = motor_angles;
      in.reference_finished = tracking && ref_time >= ref.duration();
      in.fault = master_fault || bus_failed;
      in.command = first_run_tick
                       ? PcrUserCommand::StartReference
                       : (operator_stop ? PcrUserCommand::Terminate : PcrUserCommand::None);
      first_run_tick = false;
      const PcrCommanderOutput& o = system.tick(in, motor_velocity, dt);
      if (o.state == PcrCommanderState::ReferenceTracking && !tracking) track_start = local + dt;
      if (o.terminated) {
        result.commander_termination = o.termination;
        if (o.termination == PcrTermination::TrackingFinished) {
          trigger(PcrStopReason::Finished, "finished", -1, 0);
        } else {
          trigger(PcrStopReason::Commander, "commander", -1, 0);
        }
      }
      if (!tracking && local > p_.control.start_timeout + p_.control.commander.hold_period)
        trigger(PcrStopReason::StartTimeout, "reference start not reached", -1, 0);
      if (tracking && o.state == PcrCommanderState::ReferenceTracking) {
        const Eigen::Vector2d ee = robot ? robot->ee() : tracker_ee;
        const double e = (ee - goal).norm();
        error_sum_sq += e * e;
        result.tracking_max_error = std::max(result.tracking_max_error, e);
        ++result.tracking_cycles;
      }
      current_cmd = system.currents();
      const double limit = p_.control.motor_control.current_limit;
      for (int i = 0; i < n; ++i) {
        saturated_cycles[i] =
            std::abs(current_cmd[i]) >= limit * (1 - 1e-9) ? saturated_cycles[i] + 1 : 0;
        if (saturated_cycles[i] > saturation_limit)
          trigger(PcrStopReason::CurrentSaturation, "current saturation", i, current_cmd[i]);
      }
      if (stopping) {
        trigger_time = phase_start = t;
        if (!master_fault && !bus_failed && all_masters(OdriMasterState::Running)) {
          phase = Phase::Brake;
          for (PcrMotorController& b : brake) b.reset();
        } else {
          current_cmd.setZero(n);
          stop_all();
          phase = Phase::Disable;
        }
      } else {
        send_currents(current_cmd);
      }
    }
    if (phase == Phase::Brake || phase == Phase::Ramp) {
      if (master_fault || bus_failed || !all_masters(OdriMasterState::Running)) {
        current_cmd.setZero(n);
        stop_all();
        phase = Phase::Disable;
        phase_start = t;
      }
    }
    if (phase == Phase::Brake) {
      PcrMotorSetpoint rest;
      rest.mode = PcrMotorMode::Velocity;
      bool at_rest = true;
      for (int i = 0; i < n; ++i) {
        current_cmd[i] = brake[i].update(rest, motor_angles[i], motor_velocity[i], dt);
        at_rest = at_rest && std::abs(motor_velocity[i]) < p_.rest_speed;
      }
      rest_cycles = at_rest ? rest_cycles + 1 : 0;
      if (rest_cycles >= 20 || t - phase_start > p_.stop_timeout) {
        phase = Phase::Ramp;
        phase_start = t;
      }
      send_currents(current_cmd);
    } else if (phase == Phase::Ramp) {
      const double step = p_.current_ramp_rate * dt;
      bool zero = true;
      for (int i = 0; i < n; ++i) {
        const double c = current_cmd[i];
        current_cmd[i] = std::abs(c) <= step ? 0.0 : c - std::copysign(step, c);
        zero = zero && current_cmd[i] == 0.0;
      }
      send_currents(current_cmd);
      if (zero) {
        for (int i = 0; i < n; ++i)
          result.rest_speed_at_disable =
              std::max(result.rest_speed_at_disable, std::abs(motor_velocity[i]));
        stop_all();
        phase = Phase::Disable;
        phase_start = t;
      }
    } else if (phase == Phase::Disable) {
      if (disable_cycles == 0) {
        result.stop_duration = t - trigger_time;
        if (result.rest_speed_at_disable == 0.0)
          for (int i = 0; i < n; ++i)
            result.rest_speed_at_disable =
                std::max(result.rest_speed_at_disable, std::abs(motor_velocity[i]));
      }
      if (++disable_cycles >= 10) done = true;
    } else if (phase == Phase::BringUp && t - t_begin > p_.ready_timeout + 0.5 && !stopping) {
      trigger(PcrStopReason::BringUpFailed, "bring-up timeout", -1, 0);
      stop_all();
      phase = Phase::Disable;
      phase_start = trigger_time = t;
    }
    for (int i = 0; i < n; ++i)
      result.max_current = std::max(result.max_current, std::abs(current_cmd[i]));

    // Send.
    for (OdriMaster& m : masters) {
      m.update(t);
      const int count = m.poll_outgoing(out, 64);
      const TransportStatus ss =
          send_frames(*transport, out, count, candump ? &*candump : nullptr, t);
      if (ss != TransportStatus::Ok) {
        bus_failed = true;
        bus_off_seen = bus_off_seen || ss == TransportStatus::BusOff;
        trigger(PcrStopReason::BusError,
                ss == TransportStatus::BusOff ? "bus-off" : "transport error", -1, 0);
      }
    }

    // Host work up to the send (the log column); the simulated robot's step is the plant, not
    // the executor: timed apart, excluded from the overhead.
    const double sent = monotonic_time_s();
    const double work = sent - woke;
    // The simulated robot answers within the cycle (lock-step, see the header).
    double robot_step = 0.0;
    if (robot) {
      robot->step(t, dt);
      robot_step = monotonic_time_s() - sent;
      robot_step_sum += robot_step;
    }

    // Log row.
    if (static_cast<long>(log.size()) + cols > static_cast<long>(log.capacity())) {
      trigger(PcrStopReason::LogFull, "log full", -1, 0);
      done = true;
    } else {
      const PcrArmVector& sp_pos = system.setpoint_position();
      const PcrArmVector& sp_vel = system.setpoint_velocity();
      const Eigen::Vector2d true_ee = robot ? robot->ee() : Eigen::Vector2d(NAN, NAN);
      log.push_back(t - t_begin);
      log.push_back(static_cast<double>(phase));
      log.push_back(static_cast<double>(system.commander().state()));
      log.push_back(static_cast<double>(
          phase == Phase::Run
              ? system.motor_mode()
              : (phase == Phase::Brake ? PcrMotorMode::Velocity : PcrMotorMode::Off)));
      log.push_back(goal.x());
      log.push_back(goal.y());
      log.push_back(static_cast<double>(reading));
      log.push_back(tracker_ee.x());
      log.push_back(tracker_ee.y());
      log.push_back(true_ee.x());
      log.push_back(true_ee.y());
      for (int i = 0; i < n; ++i) {
        log.push_back(current_cmd[i]);
        log.push_back(phase == Phase::Run ? sp_pos[i] : motor_angles[i]);
        log.push_back(phase == Phase::Run ? sp_vel[i] : 0.0);
        log.push_back(measured_current[i]);
        log.push_back(motor_angles[i]);
        log.push_back(motor_velocity[i]);
      }
      int error_bits = 0;
      for (int k = 0; k < boards; ++k)
        error_bits |= static_cast<int>(masters[k].feedback().status.error) << (3 * k);
      log.push_back(static_cast<double>(error_bits));
      log.push_back(pacer.lateness() * 1e6);
      log.push_back(work * 1e6);
    }
    if (p_.cycle_hook) p_.cycle_hook(cycle);
    pacer.end_cycle(robot_step);  // overhead: receive -> send + log row, robot step excluded
    ++cycle;
  }
  if (candump) candump->flush();
  const CycleTiming timing = pacer.timing();
  pacer_storage.reset();  // scheduling, affinity, memory lock and timer slack restored

  // --- result ---------------------------------------------------------------------------------
  result.reason = reason;
  result.cycles = cycle;
  result.master_state = odri_master_state_name(any_master(OdriMasterState::Fault)
                                                   ? OdriMasterState::Fault
                                                   : (all_masters(OdriMasterState::Stopped)
                                                          ? OdriMasterState::Stopped
                                                          : masters.front().state()));
  result.final_state = result.master_state;
  if (bus_failed) {
    result.boards_state_known = false;
    result.final_state = bus_off_seen ? "unknown (bus off)" : "unknown (transport error)";
  }
  result.commander_state = system.commander().state();
  result.controller_update_us = system.controller_update_us();
  if (result.tracking_cycles > 0)
    result.tracking_rmse = std::sqrt(error_sum_sq / result.tracking_cycles);
  for (std::size_t i = 0; i < system.commander().log_size(); ++i)
    result.transitions.push_back(system.commander().log(i));
  const std::string board_fault =
      reason_index >= 0 && reason_index < boards ? masters[reason_index].fault_reason() : "";
  switch (reason) {
    case PcrStopReason::Finished:
      result.message = "finished: reference '" + ref.name + "' tracked for " +
                       fmt(result.tracking_cycles * dt, 4) + " s, RMSE " +
                       fmt(result.tracking_rmse * 1e3, 3) + " mm, max " +
                       fmt(result.tracking_max_error * 1e3, 3) + " mm";
      break;
    case PcrStopReason::Commander:
      result.message = std::string("the commander ended the run: ") +
                       to_string(result.commander_termination) + " (state " +
                       to_string(result.commander_state) + ")";
      break;
    case PcrStopReason::StartTimeout:
      result.message = "did not reach the reference's start " + point(ref.waypoints.front()) +
                       " within " + fmt(p_.control.start_timeout) + " s (EE at " +
                       point(tracker_ee) + ")";
      break;
    case PcrStopReason::StartNotHome:
      result.message = "motor " + std::to_string(reason_index) + " is at " + fmt(reason_value) +
                       " rad, not at home (tolerance " + fmt(p_.home_tolerance) +
                       " rad): home the robot first";
      break;
    case PcrStopReason::CurrentSaturation:
      result.message = "motor " + std::to_string(reason_index) + " (board " +
                       std::to_string(reason_index / 2) + ") at the current limit " +
                       fmt(std::abs(reason_value)) + " A for more than " + fmt(p_.saturation_time) +
                       " s";
      break;
    case PcrStopReason::FeedbackTimeout:
    case PcrStopReason::BoardError:
    case PcrStopReason::InvalidCommand:
    case PcrStopReason::BringUpFailed:
      result.message =
          board_fault.empty() ? std::string(reason_text ? reason_text : "") : board_fault;
      break;
    case PcrStopReason::BusError:
      result.message = std::string(reason_text) + " on " + transport->name() +
                       (transport->last_error().empty() ? "" : ": " + transport->last_error()) +
                       "; the stop sequence could not be sent: the boards' own CAN receive "
                       "timeout (" +
                       std::to_string(p_.board_receive_timeout_ms) + " ms) zeroes the currents";
      break;
    default: result.message = reason_text ? reason_text : ""; break;
  }
  if (reason != PcrStopReason::Commander && result.commander_termination != PcrTermination::None &&
      reason != PcrStopReason::Finished)
    result.message += std::string(" (commander: ") + to_string(result.commander_termination) + ")";
  record_loop_timing(timing, cycle > 0 ? robot_step_sum / cycle * 1e6 : 0.0, result);
  result.frames_sent = transport->counters().frames_sent;
  result.frames_received = transport->counters().frames_received;
  for (const OdriMaster& m : masters) result.malformed_received += m.counters().malformed;

  if (!result.log_csv.empty()) {
    std::string text;
    text.reserve(log.size() * 12 + 4096);
    text +=
        "# trajcal execute log (pcr)\n# stop_reason: " + std::string(pcr_stop_reason_name(reason)) +
        "\n# message: " + result.message + "\n# final_state: " + result.final_state +
        "\n# commander_state: " + to_string(result.commander_state) +
        "\n# commander_termination: " + to_string(result.commander_termination) +
        "\n# controller: " + to_string(result.controller) + "\n# reference: " + ref.name +
        "\n# tracker: " + result.tracker_note + "\n# cycles: " + std::to_string(cycle) + "\n";
    text +=
        "t,phase,commander_state,motor_mode,goal_x_m,goal_y_m,tracker,tracker_x_m,tracker_y_m,"
        "ee_x_m,ee_y_m";
    for (int i = 0; i < n; ++i) {
      const std::string m = std::to_string(i);
      text += ",cmd_current" + m + "_A,setpoint_q" + m + "_rad,setpoint_qdot" + m +
              "_rad_s,current" + m + "_A,q" + m + "_rad,qdot" + m + "_rad_s";
    }
    text += ",board_errors,late_us,work_us\n";
    char b[64];
    const long rows = static_cast<long>(log.size()) / cols;
    for (long r = 0; r < rows; ++r) {
      const double* row = &log[r * cols];
      std::snprintf(b, sizeof b, "%.6f,%s,", row[0], phase_name(static_cast<int>(row[1])));
      text += b;
      text += to_string(static_cast<PcrCommanderState>(static_cast<int>(row[2])));
      text += ",";
      text += to_string(static_cast<PcrMotorMode>(static_cast<int>(row[3])));
      std::snprintf(b, sizeof b, ",%.9g,%.9g,%s", row[4], row[5],
                    reading_name(static_cast<int>(row[6])));
      text += b;
      for (int c = 7; c < 11 + kMotorColumns * n; ++c) {
        std::snprintf(b, sizeof b, ",%.9g", row[c]);
        text += b;
      }
      std::snprintf(b, sizeof b, ",0x%03X,%.1f,%.1f\n", static_cast<unsigned>(row[cols - 3]),
                    row[cols - 2], row[cols - 1]);
      text += b;
    }
    for (const PcrTransition& tr : result.transitions) {
      std::snprintf(b, sizeof b, "# transition t=%.3f: ", tr.time);
      text += b;
      text +=
          std::string(to_string(tr.from)) + " -> " + to_string(tr.to) +
          (tr.cause == PcrTermination::None ? "" : std::string(" (") + to_string(tr.cause) + ")") +
          "\n";
    }
    text += "# end: " + std::string(pcr_stop_reason_name(reason)) + "\n";
    write_file_atomically(result.log_csv, text);
  }
  return result;
}

}  // namespace trajcal::can
