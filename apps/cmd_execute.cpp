// trajcal execute: validate a joint trajectory, check the bus budget, bring the CiA 402 drives
// up and stream the plan at 1 kHz with the executor's monitors (hardware/executor.hpp).
// Ctrl-C is the operator stop (controlled stop). Exit: 0 finished, 1 stopped by a monitor or a
// fault (the JSON / the log say why), 2 bad input.
//
// drives.yaml (all keys optional except that joints named must be the chain's):
//   bitrate: 1000000          # [bit/s] of the bus (SLCAN: S-code; SocketCAN: set by ip link)
//   cycle_rate: 1000          # [Hz] SYNC / set-point rate; the plan is resampled to it
//   heartbeat_period_ms: 20   # drive heartbeat producer time
//   following_error_limit: 0.05   # [rad]
//   start_tolerance: 0.01     # [rad]
//   stop_deceleration: 5.0    # [rad/s^2]
//   acceleration_limit: 10.0  # [rad/s^2] default for every joint
//   observer_threshold: 10.0  # [N m] collision observer, every joint
//   torque_feedback: true     # map current / torque actual into TPDO2 (observer on measured
//                             # torque); false: 4-byte TPDO2, observer on the model torque
//   joints:                   # per chain joint; missing joints: node = chain index + 1
//     left_joint1: {node: 2, counts_per_radian: 166886.05, acceleration_limit: 8.0,
//                   gear_ratio: 100}   # gear_ratio: instead of reading 0x6091 from the drive
// Without --drives: nodes 1..n, 2^20 counts per revolution, 1 Mbit/s, 1 kHz.
//
// A continuum robot (the robot file has a `pcr:` section, e.g. --robot pcr) runs the PCR path
// instead (hardware/pcr_executor.hpp): --plan is a PCR reference (a thesis reference name or a
// CSV x,y [m] / t,x,y, as `trajcal pcr track --traj` takes; --period s per waypoint for x,y),
// executed on the ODRI boards with --controller cc|pid|model, the commander state machine and
// its termination causes; --bus sim simulates the boards, the rod-model arms and the tracker.
#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <iostream>
#include <memory>

#include "apps/cli_common.hpp"
#include "apps/commands.hpp"
#include "hardware/bus_budget.hpp"
#include "hardware/executor.hpp"
#include "hardware/pcr_executor.hpp"
#include "planners/pcr_sim.hpp"
#include "problems/dynamics.hpp"
#include "problems/error.hpp"
#include "problems/pcr_model.hpp"
#include "problems/yaml_location.hpp"

namespace trajcal::cli {
namespace {

struct ExecuteOptions {
  CommonOptions common;
  std::string chain, plan, bus = "sim", drives, log;
  std::string controller;  // PCR only: cc | pid | model (default pid)
  double period = 0.2;     // PCR only: seconds per reference waypoint (x,y files, names)
  bool dry_run = false, no_approach = false, candump = false, no_realtime = false;
};

nlohmann::json budget_json(const can::BusBudget& budget) {
  return {{"load", budget.load},
          {"frames_per_cycle_tx", budget.frames_per_cycle_tx},
          {"frames_per_cycle_rx", budget.frames_per_cycle_rx},
          {"bits_per_cycle", budget.bits_per_cycle},
          {"verdict", can::bus_budget_verdict_name(budget.verdict)},
          {"message", budget.message}};
}

// Loop timing and real-time state: the same fields in ArmExecutorResult and PcrExecutorResult.
template <typename Result>
void add_loop_timing_json(const Result& r, nlohmann::json& j) {
  j["deadline_misses"] = r.deadline_misses;
  j["period_error_us"] = {{"p50", r.period_error_p50_us},
                          {"p99", r.period_error_p99_us},
                          {"max", r.period_error_max_us}};
  j["overhead_us"] = {{"mean", r.overhead_mean_us}, {"p99", r.overhead_p99_us}};
  j["sim_step_mean_us"] = r.sim_step_mean_us;
  j["realtime"] = {{"sched_fifo", r.realtime_scheduling},
                   {"mlockall", r.memory_locked},
                   {"pinned_cpu", r.pinned_cpu},
                   {"note", r.realtime_note}};
}

std::atomic<bool> g_operator_stop{false};
extern "C" void on_sigint(int) {
  g_operator_stop.store(true);
}

struct DrivesFile {
  int bitrate = 1000000;
  double cycle_rate = 1000.0;
  int heartbeat_period_ms = 20;
  double following_error_limit = 0.05, start_tolerance = 0.01, stop_deceleration = 5.0;
  double acceleration_limit = 10.0, observer_threshold = 10.0;
  bool torque_feedback = true;
  std::vector<int> nodes;
  std::vector<double> counts_per_radian, acceleration, gear_ratio;  // gear_ratio 0: from drive
};

DrivesFile load_drives(const std::string& path, const std::vector<std::string>& joints) {
  DrivesFile d;
  const int n = static_cast<int>(joints.size());
  for (int i = 0; i < n; ++i) d.nodes.push_back(i + 1);
  d.counts_per_radian.assign(n, can::Cia402JointConfig::kDefaultCountsPerRadian);
  d.gear_ratio.assign(n, 0.0);
  if (path.empty()) {
    d.acceleration.assign(n, d.acceleration_limit);
    return d;
  }
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const YAML::BadFile&) {
    throw Error(path + ": cannot open drives file");
  } catch (const YAML::Exception& e) {
    throw Error(path + ":" + std::to_string(e.mark.line + 1) + ": " + e.msg);
  }
  if (!root.IsMap()) throw Error(path + ": drives file must be a mapping");
  const auto number = [&](const YAML::Node& node, const std::string& key, double lo) {
    double v;
    try {
      v = node.as<double>();
    } catch (const YAML::Exception&) {
      throw Error(yaml_location(path, node) + ": " + key + " must be a number");
    }
    if (!std::isfinite(v) || v < lo)
      throw Error(yaml_location(path, node) + ": " + key + " must be >= " + format_number(lo));
    return v;
  };
  for (const auto& kv : root) {
    const std::string key = kv.first.as<std::string>();
    const YAML::Node& v = kv.second;
    if (key == "bitrate")
      d.bitrate = static_cast<int>(number(v, key, 1));
    else if (key == "cycle_rate")
      d.cycle_rate = number(v, key, 1);
    else if (key == "heartbeat_period_ms")
      d.heartbeat_period_ms = static_cast<int>(number(v, key, 1));
    else if (key == "following_error_limit")
      d.following_error_limit = number(v, key, 1e-9);
    else if (key == "start_tolerance")
      d.start_tolerance = number(v, key, 0);
    else if (key == "stop_deceleration")
      d.stop_deceleration = number(v, key, 1e-9);
    else if (key == "acceleration_limit")
      d.acceleration_limit = number(v, key, 1e-9);
    else if (key == "observer_threshold")
      d.observer_threshold = number(v, key, 1e-9);
    else if (key == "torque_feedback") {
      try {
        d.torque_feedback = v.as<bool>();
      } catch (const YAML::Exception&) {
        throw Error(yaml_location(path, v) + ": torque_feedback must be true or false");
      }
    } else if (key != "joints")
      throw Error(yaml_location(path, kv.first) + ": unknown key '" + key + "'");
  }
  d.acceleration.assign(n, d.acceleration_limit);
  const YAML::Node js = root["joints"];
  if (js) {
    if (!js.IsMap()) throw Error(yaml_location(path, js) + ": joints must be a mapping");
    for (const auto& kv : js) {
      const std::string name = kv.first.as<std::string>();
      const auto it = std::find(joints.begin(), joints.end(), name);
      if (it == joints.end())
        throw Error(yaml_location(path, kv.first) + ": joint '" + name + "' is not in the chain");
      const int i = static_cast<int>(it - joints.begin());
      for (const auto& f : kv.second) {
        const std::string key = f.first.as<std::string>();
        if (key == "node")
          d.nodes[i] = static_cast<int>(number(f.second, key, 1));
        else if (key == "counts_per_radian")
          d.counts_per_radian[i] = number(f.second, key, 1e-9);
        else if (key == "acceleration_limit")
          d.acceleration[i] = number(f.second, key, 1e-9);
        else if (key == "gear_ratio")
          d.gear_ratio[i] = number(f.second, key, 1e-9);
        else
          throw Error(yaml_location(path, f.first) + ": unknown joint key '" + key + "'");
      }
      if (d.nodes[i] > 127) throw Error(yaml_location(path, kv.second) + ": node must be 1..127");
    }
  }
  for (int i = 0; i < n; ++i)
    for (int k = 0; k < i; ++k)
      if (d.nodes[i] == d.nodes[k])
        throw Error(path + ": joints " + joints[k] + " and " + joints[i] + " share node " +
                    std::to_string(d.nodes[i]));
  return d;
}

// Installs the SIGINT handler (operator stop) for the lifetime of the object.
class OperatorStopScope {
 public:
  OperatorStopScope() {
    g_operator_stop = false;
    struct sigaction action {};
    action.sa_handler = on_sigint;
    sigemptyset(&action.sa_mask);
    sigaction(SIGINT, &action, &previous_);
  }
  ~OperatorStopScope() { sigaction(SIGINT, &previous_, nullptr); }
  OperatorStopScope(const OperatorStopScope&) = delete;
  OperatorStopScope& operator=(const OperatorStopScope&) = delete;

 private:
  struct sigaction previous_ {};
};

int run_execute_pcr(const ExecuteOptions& o, const PcrParameters& params) {
  if (!o.chain.empty())
    throw Error("--chain: robot " + params.name + " is a continuum robot (PCR), it has no chains");
  if (!o.drives.empty())
    throw Error("--drives: robot " + params.name +
                " is a continuum robot (PCR): its ODRI boards take no drives file");
  if (o.no_approach)
    warn(
        "--no-approach does not apply to the PCR: the commander moves to the reference's start "
        "(REFERENCE_STARTING)");
  const PcrModel model(params);
  can::PcrExecutorParameters p;
  p.control.controller = parse_pcr_controller(o.controller.empty() ? "pid" : o.controller);
  if (!(o.period > 0) || !std::isfinite(o.period)) throw Error("--period must be > 0 s");
  p.bus = o.bus;
  p.realtime = !o.no_realtime;
  p.log_dir = o.log;
  p.candump = o.candump && !o.log.empty();
  const can::PcrExecutionReference reference = can::load_pcr_execution_reference(o.plan, o.period);
  can::PcrReferenceLimits limits;
  limits.control_period = p.control.control_period;
  limits.max_reference_speed = p.max_reference_speed;
  can::validate_pcr_reference(model, reference, limits);  // exit 2
  const int boards = (model.num_arms() + 1) / 2;
  const can::BusBudget budget =
      can::pcr_bus_budget(boards, p.bitrate, 1.0 / p.control.control_period);
  const bool simulated = o.bus == "sim";
  if (budget.verdict == can::BusBudget::Verdict::Refuse && !simulated)
    throw Error(o.bus + ": " + budget.message);
  if (budget.verdict != can::BusBudget::Verdict::Ok)
    warn(budget.message + (simulated ? " (not enforced on the simulated bus)" : ""));

  const PcrReference& ref = reference.reference;
  nlohmann::json j;
  j["robot"] = params.name;
  j["kind"] = "pcr";
  j["controller"] = to_string(p.control.controller);
  j["plan"] = o.plan;
  j["waypoints"] = ref.waypoints.size();
  j["waypoint_period_s"] = ref.waypoint_period;
  j["duration_s"] = ref.duration();
  j["path_length_m"] = ref.path_length();
  j["boards"] = boards;
  j["bus"] = o.bus;
  j["bus_budget"] = budget_json(budget);
  if (o.dry_run) {
    j["dry_run"] = true;
    if (o.common.json) {
      std::cout << j.dump(2) << "\n";
    } else {
      std::printf(
          "reference %s: %zu waypoints, %.3f s (%.3f s per waypoint), path %.3f m, robot %s (%d "
          "arms, %d ODRI board%s), controller %s: valid\n",
          o.plan.c_str(), ref.waypoints.size(), ref.duration(), ref.waypoint_period,
          ref.path_length(), params.name.c_str(), model.num_arms(), boards, boards == 1 ? "" : "s",
          to_string(p.control.controller));
      std::printf("%s\n", budget.message.c_str());
      std::printf("dry run: nothing was enabled\n");
    }
    return 0;
  }

  can::PcrExecutorResult r;
  {
    OperatorStopScope operator_stop;
    p.stop_flag = &g_operator_stop;
    can::PcrExecutor executor(model, p);
    r = executor.run(reference);
  }
  const bool finished = r.reason == can::PcrStopReason::Finished;
  j["result"] = can::pcr_stop_reason_name(r.reason);
  j["finished"] = finished;
  j["message"] = r.message;
  j["final_state"] = r.final_state;
  j["boards_state_known"] = r.boards_state_known;
  j["master_state"] = r.master_state;
  j["commander_state"] = to_string(r.commander_state);
  j["commander_termination"] = to_string(r.commander_termination);
  j["cycles"] = r.cycles;
  j["tracking_cycles"] = r.tracking_cycles;
  add_loop_timing_json(r, j);
  j["controller_update_us"] = r.controller_update_us;
  j["tracking"] = {{"rmse_m", r.tracking_rmse}, {"max_error_m", r.tracking_max_error}};
  j["max_current_A"] = r.max_current;
  j["stop_duration_s"] = r.stop_duration;
  j["rest_speed_at_disable_rad_s"] = r.rest_speed_at_disable;
  j["tracker"] = r.tracker_note;
  j["frames"] = {{"sent", r.frames_sent},
                 {"received", r.frames_received},
                 {"malformed", r.malformed_received},
                 {"unknown", r.unknown_received}};
  nlohmann::json transitions = nlohmann::json::array();
  for (const PcrTransition& t : r.transitions)
    transitions.push_back({{"t_s", t.time},
                           {"from", to_string(t.from)},
                           {"to", to_string(t.to)},
                           {"cause", to_string(t.cause)}});
  j["transitions"] = transitions;
  if (!r.log_csv.empty()) j["log"] = r.log_csv;
  if (!r.candump_log.empty()) j["candump"] = r.candump_log;
  if (o.common.json) {
    std::cout << j.dump(2) << "\n";
  } else {
    std::printf("%s: %s\n", can::pcr_stop_reason_name(r.reason), r.message.c_str());
    std::printf("final state %s, commander %s (last termination %s); %ld cycles (%ld tracking)\n",
                r.final_state.c_str(), to_string(r.commander_state),
                to_string(r.commander_termination), r.cycles, r.tracking_cycles);
    std::printf(
        "tracking RMSE %.1f mm, max %.1f mm (controller %s, %.1f us per update); max "
        "current %.2f A\n",
        r.tracking_rmse * 1e3, r.tracking_max_error * 1e3, to_string(r.controller),
        r.controller_update_us, r.max_current);
    std::printf(
        "period error p50 %.1f us, p99 %.1f us, max %.1f us; deadline misses %ld; overhead "
        "mean %.1f us, p99 %.1f us\n",
        r.period_error_p50_us, r.period_error_p99_us, r.period_error_max_us, r.deadline_misses,
        r.overhead_mean_us, r.overhead_p99_us);
    std::printf("frames sent %ld, received %ld (malformed %ld, unknown %ld); %s\n", r.frames_sent,
                r.frames_received, r.malformed_received, r.unknown_received,
                budget.message.c_str());
    std::printf("tracker: %s\n", r.tracker_note.c_str());
    std::printf("real time: %s\n", r.realtime_note.empty() ? "SCHED_FIFO + mlockall granted"
                                                           : r.realtime_note.c_str());
    if (!r.log_csv.empty()) std::printf("log: %s\n", r.log_csv.c_str());
    if (!r.candump_log.empty()) std::printf("candump: %s\n", r.candump_log.c_str());
  }
  return finished ? 0 : 1;
}

int run_execute(const ExecuteOptions& o) {
  const RobotDescription description = load_robot_description(o.common.robot);
  if (description.kind == RobotKind::Pcr) return run_execute_pcr(o, *description.pcr);
  if (!o.controller.empty())
    throw Error("--controller applies to continuum robots (PCR) only; robot " + o.common.robot +
                " is an arm");
  const Robot robot = load_robot(o.common.robot);
  std::string chain_spec = o.chain;
  if (chain_spec.empty()) {
    if (robot.chains.size() != 1) {
      std::string names;
      for (const auto& c : robot.chains) names += " " + c.name;
      throw Error("robot " + robot.name + " has " + std::to_string(robot.chains.size()) +
                  " chains (" + names.substr(names.empty() ? 0 : 1) + "): pick one with --chain");
    }
    chain_spec = robot.chains[0].name;
  }
  const Chain chain = robot.resolve_chain(chain_spec);
  const std::vector<std::string>& names = chain.joint_names();
  const int n = chain.dof();
  const DrivesFile drives = load_drives(o.drives, names);

  can::ArmExecutorParameters p;
  p.limits.joint_names = names;
  for (int i = 0; i < n; ++i) {
    p.limits.lower.push_back(chain.lower_limits()[i]);
    p.limits.upper.push_back(chain.upper_limits()[i]);
    p.limits.velocity.push_back(chain.velocity_limits()[i]);
  }
  p.limits.acceleration = drives.acceleration;
  p.bus = o.bus;
  p.bitrate = drives.bitrate;
  p.node_ids = drives.nodes;
  p.counts_per_radian = drives.counts_per_radian;
  p.sample_period = 1.0 / drives.cycle_rate;
  p.following_error_limit = drives.following_error_limit;
  p.start_tolerance = drives.start_tolerance;
  p.stop_deceleration = drives.stop_deceleration;
  p.allow_approach = !o.no_approach;
  p.realtime = !o.no_realtime;
  p.log_dir = o.log;
  p.candump = o.candump && !o.log.empty();
  p.master.heartbeat_period_ms = drives.heartbeat_period_ms;
  p.master.heartbeat_timeout = std::max(0.1, 5e-3 * drives.heartbeat_period_ms);
  p.observer_threshold = {drives.observer_threshold};
  p.torque_feedback = drives.torque_feedback;
  if (std::all_of(drives.gear_ratio.begin(), drives.gear_ratio.end(),
                  [](double g) { return g > 0.0; }))
    p.gear_ratios = drives.gear_ratio;
  else if (std::any_of(drives.gear_ratio.begin(), drives.gear_ratio.end(),
                       [](double g) { return g > 0.0; }))
    throw Error(o.drives + ": gear_ratio must be given for every joint or for none");
  std::string observer_note;
  try {
    p.observer_model =
        std::make_shared<RigidBodyModel>(*robot.model, chain.base_frame(), chain.tip_frame());
  } catch (const Error& e) {
    observer_note = std::string("collision observer disabled: ") + e.what();
  }

  can::BusBudgetInput budget_in;
  budget_in.nodes = n;
  budget_in.bitrate = drives.bitrate;
  budget_in.cycle_rate = drives.cycle_rate;
  budget_in.heartbeat_period = 1e-3 * drives.heartbeat_period_ms;
  budget_in.torque_feedback = drives.torque_feedback;
  const can::BusBudget budget = can::compute_bus_budget(budget_in);
  const bool simulated = o.bus == "sim";

  const can::RawPlan raw = can::load_plan_csv(o.plan, names);
  const can::ArmPlan plan = can::validate_arm_plan(raw, p.limits, p.sample_period);  // exit 2

  if (budget.verdict == can::BusBudget::Verdict::Refuse && !simulated)
    throw Error(o.bus + ": " + budget.message);
  if (budget.verdict != can::BusBudget::Verdict::Ok)
    warn(budget.message + (simulated ? " (not enforced on the simulated bus)" : ""));

  nlohmann::json j;
  j["robot"] = robot.name;
  j["chain"] = chain_spec;
  j["joints"] = names;
  j["plan"] = o.plan;
  j["samples"] = plan.samples();
  j["duration_s"] = (plan.samples() - 1) * plan.sample_period;
  j["resampled"] =
      raw.t.size() != plan.q.size() ||
      std::abs((raw.t.size() > 1 ? raw.t[1] - raw.t[0] : p.sample_period) - p.sample_period) > 1e-9;
  j["bus"] = o.bus;
  j["bus_budget"] = budget_json(budget);
  if (o.dry_run) {
    j["dry_run"] = true;
    if (o.common.json) {
      std::cout << j.dump(2) << "\n";
    } else {
      std::printf("plan %s: %d samples, %.3f s at %.0f Hz, %d joints (%s chain %s): valid\n",
                  o.plan.c_str(), plan.samples(), (plan.samples() - 1) * plan.sample_period,
                  drives.cycle_rate, n, robot.name.c_str(), chain_spec.c_str());
      std::printf("%s\n", budget.message.c_str());
      std::printf("dry run: nothing was enabled\n");
    }
    return 0;
  }

  g_operator_stop = false;
  p.stop_flag = &g_operator_stop;
  struct sigaction action {
  }, previous{};
  action.sa_handler = on_sigint;
  sigemptyset(&action.sa_mask);
  sigaction(SIGINT, &action, &previous);
  can::ArmExecutorResult r;
  try {
    can::ArmExecutor executor(p);
    r = executor.run(plan);
  } catch (...) {
    sigaction(SIGINT, &previous, nullptr);
    throw;
  }
  sigaction(SIGINT, &previous, nullptr);
  if (!observer_note.empty()) r.observer_note = observer_note;

  j["result"] = can::stop_reason_name(r.reason);
  j["finished"] = r.reason == can::StopReason::Finished;
  j["message"] = r.message;
  j["final_state"] = r.final_state;
  j["drives_state_known"] = r.drives_state_known;
  j["master_state"] = r.master_state;
  if (r.stop_time >= 0.0) j["stop_time_s"] = r.stop_time;
  if (r.stop_joint >= 0) j["stop_joint"] = r.stop_joint;
  j["cycles"] = r.cycles;
  j["plan_samples_streamed"] = r.plan_samples_streamed;
  add_loop_timing_json(r, j);
  j["max_following_error"] = r.max_following_error;
  j["approach_duration_s"] = r.approach_duration;
  j["observer"] = {{"enabled", r.observer_enabled},
                   {"note", r.observer_note},
                   {"torque", r.observer_torque},
                   {"threshold", r.observer_threshold},
                   {"max_ratio", r.max_observer_ratio}};
  j["frames"] = {{"sent", r.frames_sent},
                 {"received", r.frames_received},
                 {"malformed", r.malformed_received}};
  if (!r.log_csv.empty()) j["log"] = r.log_csv;
  if (!r.candump_log.empty()) j["candump"] = r.candump_log;
  if (o.common.json) {
    std::cout << j.dump(2) << "\n";
  } else {
    std::printf("%s: %s\n", can::stop_reason_name(r.reason), r.message.c_str());
    std::printf("final state %s; %ld cycles (%ld plan samples), approach %.3f s\n",
                r.final_state.c_str(), r.cycles, r.plan_samples_streamed, r.approach_duration);
    std::printf(
        "period error p50 %.1f us, p99 %.1f us, max %.1f us; deadline misses %ld; overhead "
        "mean %.1f us, p99 %.1f us\n",
        r.period_error_p50_us, r.period_error_p99_us, r.period_error_max_us, r.deadline_misses,
        r.overhead_mean_us, r.overhead_p99_us);
    std::printf("max following error %.5f rad; %s\n", r.max_following_error,
                budget.message.c_str());
    std::printf("real time: %s\n", r.realtime_note.empty() ? "SCHED_FIFO + mlockall granted"
                                                           : r.realtime_note.c_str());
    std::printf("%s\n", r.observer_note.c_str());
    if (!r.log_csv.empty()) std::printf("log: %s\n", r.log_csv.c_str());
    if (!r.candump_log.empty()) std::printf("candump: %s\n", r.candump_log.c_str());
  }
  return r.reason == can::StopReason::Finished ? 0 : 1;
}

}  // namespace

Runner register_execute(CLI::App& app) {
  auto o = std::make_shared<ExecuteOptions>();
  CLI::App* cmd = app.add_subcommand(
      "execute",
      "validate a joint trajectory (or a PCR reference) and run it on CiA 402 drives (or ODRI "
      "boards) over CAN (1 kHz)");
  add_common(*cmd, o->common);
  cmd->add_option("--chain", o->chain, "chain whose joints the plan drives (NAME or BASE:TIP)");
  cmd->add_option("--plan", o->plan,
                  "trajectory CSV (`t,<joint names>`, trajcal traj / plan); PCR: a reference "
                  "(circle, square, zigzag, hline, vline or a CSV x,y / t,x,y [m])")
      ->required();
  cmd->add_option("--controller", o->controller,
                  "PCR robot controller: cc (differential CC), pid (prismatic PID, default) or "
                  "model (rod-model feed-forward)");
  cmd->add_option("--period", o->period, "PCR: seconds per reference waypoint (x,y files, names)")
      ->capture_default_str();
  cmd->add_option(
      "--bus", o->bus,
      "sim (simulated drives) | virtual:NAME | socketcan:IFACE | slcan:DEVICE[@BITRATE]");
  cmd->add_option("--drives", o->drives, "drives YAML: node ids, counts per radian, bit rate");
  cmd->add_option("--log", o->log, "directory for execute.csv (and the candump log)");
  cmd->add_flag("--candump", o->candump, "also write DIR/execute.candump.log (needs --log)");
  cmd->add_flag("--dry-run", o->dry_run, "validate and print the bus budget; enable nothing");
  cmd->add_flag("--no-approach", o->no_approach,
                "refuse instead of moving to the plan's start when the drives are elsewhere");
  cmd->add_flag("--no-realtime", o->no_realtime, "do not try SCHED_FIFO / mlockall");
  return [o] { return run_execute(*o); };
}

}  // namespace trajcal::cli
