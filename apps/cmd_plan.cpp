// trajcal plan: one plan job (planners/plan_job.hpp) -> verified, smoothed joint trajectory
// (OUT/NAME.csv) and report (OUT/NAME.json), with a short summary on stdout.
#include <cstdio>
#include <iostream>

#include "apps/cli_common.hpp"
#include "apps/commands.hpp"
#include "planners/plan_job.hpp"
#include "problems/error.hpp"

namespace trajcal::cli {
namespace {

struct PlanOptions {
  std::string job, out;
  bool json = false;
};

double num(const nlohmann::json& j, const char* key, double fallback = 0.0) {
  const auto it = j.find(key);
  return it != j.end() && it->is_number() ? it->get<double>() : fallback;
}

void print_summary(const PlanJob& job, const PlanJobReport& r) {
  const nlohmann::json& j = r.json;
  std::printf("plan %s: %s (%s)\n", job.name.c_str(), r.status.c_str(), r.message.c_str());
  const auto row = [](const char* key, const std::string& value) {
    std::printf("  %-16s %s\n", key, value.c_str());
  };
  const auto ms = [&](const char* key) { return format_number(1e3 * num(j, key), 4) + " ms"; };
  row("robot", j.value("robot", std::string()));
  row("group", job.group_name + " (" + std::to_string(job.group_joints.size()) + " joints)");
  if (job.coordinated) {
    row("move", "coordinated, " + std::to_string(job.coordinated->steps) + " steps");
  } else {
    row("planner", job.planner.planner + ", seed " + std::to_string(job.planner.seed) +
                       ", time limit " + format_number(job.planner.time_limit, 3) + " s");
    row("goal", "reached goal " + std::to_string(j.value("goal_index", -1)) + " of " +
                    std::to_string(job.goals.size()) + " (" +
                    std::to_string(j.value("goal_states", 0)) + " goal states)");
    row("planning",
        ms("planning_time_s") + " (" + std::to_string(j.value("restarts", 0)) + " planner runs)");
    row("simplification", ms("simplification_time_s"));
  }
  row("verification", ms("verification_time_s"));
  row("IK", ms("ik_time_s"));
  row("smoothing", ms("smoothing_time_s"));
  if (r.solved()) {
    row("path", format_number(num(j, "path_length"), 4) + " rad, " +
                    std::to_string(j.value("waypoints", 0)) + " waypoints");
    const auto clearance = j.find("min_clearance_m");
    if (clearance != j.end() && clearance->is_number())
      row("min clearance", format_number(1e3 * clearance->get<double>(), 4) + " mm");
    if (job.coordinated) {
      char text[128];
      std::snprintf(text, sizeof text, "max error %.1e m, %.1e rad along the waypoints",
                    num(j, "max_relative_position_error"),
                    num(j, "max_relative_orientation_error"));
      row("relative pose", text);
    }
    row("trajectory", format_number(num(j, "duration_s"), 4) + " s, " +
                          std::to_string(j.value("samples", 0)) + " samples -> " +
                          r.trajectory_csv);
  }
  row("report", r.report_json);
}

}  // namespace

Runner register_plan(CLI::App& app) {
  auto o = std::make_shared<PlanOptions>();
  CLI::App* cmd = app.add_subcommand(
      "plan", "plan job YAML -> collision-free, verified, smoothed joint trajectory (CSV + JSON)");
  cmd->add_option("job", o->job, "plan job YAML (see examples/jobs/README.md)")->required();
  cmd->add_option("--out,-o", o->out, "output folder (NAME.csv, NAME.json)")->required();
  cmd->add_flag("--json", o->json, "print exactly one JSON object (the report) on stdout");
  return [o] {
    const PlanJob job = load_plan_job(o->job);
    const PlanJobReport r = run_plan_job(job, o->out);
    if (r.status == "error") throw Error(job.source + ": " + r.message);
    if (o->json)
      std::cout << r.json.dump(2) << "\n";
    else
      print_summary(job, r);
    return r.solved() ? 0 : 1;
  };
}

}  // namespace trajcal::cli
