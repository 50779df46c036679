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
//   joints:                   # per chain joint; missing joints: node = chain index + 1
//     left_joint1: {node: 2, counts_per_radian: 166886.05, acceleration_limit: 8.0}
// Without --drives: nodes 1..n, 2^20 counts per revolution, 1 Mbit/s, 1 kHz.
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
#include "problems/dynamics.hpp"
#include "problems/error.hpp"
#include "problems/yaml_location.hpp"

namespace trajcal::cli {
namespace {

struct ExecuteOptions {
  CommonOptions common;
  std::string chain, plan, bus = "sim", drives, log;
  bool dry_run = false, no_approach = false, candump = false, no_realtime = false;
};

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
  std::vector<int> nodes;
  std::vector<double> counts_per_radian, acceleration;
};

DrivesFile load_drives(const std::string& path, const std::vector<std::string>& joints) {
  DrivesFile d;
  const int n = static_cast<int>(joints.size());
  for (int i = 0; i < n; ++i) d.nodes.push_back(i + 1);
  d.counts_per_radian.assign(n, can::Cia402JointConfig::kDefaultCountsPerRadian);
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
    else if (key != "joints")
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

int run_execute(const ExecuteOptions& o) {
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
  j["bus_budget"] = {{"load", budget.load},
                     {"frames_per_cycle_tx", budget.frames_per_cycle_tx},
                     {"frames_per_cycle_rx", budget.frames_per_cycle_rx},
                     {"bits_per_cycle", budget.bits_per_cycle},
                     {"verdict", can::bus_budget_verdict_name(budget.verdict)},
                     {"message", budget.message}};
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
  j["cycles"] = r.cycles;
  j["plan_samples_streamed"] = r.plan_samples_streamed;
  j["deadline_misses"] = r.deadline_misses;
  j["period_error_us"] = {{"p50", r.period_error_p50_us},
                          {"p99", r.period_error_p99_us},
                          {"max", r.period_error_max_us}};
  j["overhead_us"] = {{"mean", r.overhead_mean_us}, {"p99", r.overhead_p99_us}};
  j["max_following_error"] = r.max_following_error;
  j["approach_duration_s"] = r.approach_duration;
  j["realtime"] = {{"sched_fifo", r.realtime_scheduling},
                   {"mlockall", r.memory_locked},
                   {"note", r.realtime_note}};
  j["observer"] = {{"enabled", r.observer_enabled}, {"note", r.observer_note}};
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
      "execute", "validate a joint trajectory and run it on CiA 402 drives over CAN (1 kHz)");
  add_common(*cmd, o->common);
  cmd->add_option("--chain", o->chain, "chain whose joints the plan drives (NAME or BASE:TIP)");
  cmd->add_option("--plan", o->plan, "trajectory CSV (`t,<joint names>`, trajcal traj / plan)")
      ->required();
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
