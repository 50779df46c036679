// trajcal batch: a manifest of plan jobs run on a pool of worker threads (apps/batch_runner.hpp),
// one PlanJobCache per worker, trajectories and reports under OUT/trajectories/, merged results
// in OUT/results.jsonl, and a summary table (one row per job) at the end.
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <thread>

#include "apps/batch_runner.hpp"
#include "apps/cli_common.hpp"
#include "apps/commands.hpp"
#include "planners/plan_job.hpp"
#include "problems/error.hpp"

namespace fs = std::filesystem;

namespace trajcal::cli {
namespace {

struct BatchCliOptions {
  std::string manifest, out;
  int threads = 1;
  bool no_resume = false;
  bool json = false;
};

std::string cell(const nlohmann::json& result, const char* key, double scale, int decimals) {
  const auto it = result.find(key);
  if (it == result.end() || !it->is_number()) return "-";
  char buffer[48];
  std::snprintf(buffer, sizeof buffer, "%.*f", decimals, scale * it->get<double>());
  return buffer;
}

int run_batch_command(const BatchCliOptions& o) {
  const BatchManifest manifest = load_batch_manifest(o.manifest);
  check_plan_job_defaults(manifest.defaults, manifest.path + ": defaults");
  const int threads = o.threads > 0
                          ? o.threads
                          : static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  const fs::path trajectories = fs::path(o.out) / "trajectories";
  std::vector<std::unique_ptr<PlanJobCache>> caches;
  for (int i = 0; i < threads; ++i) caches.push_back(std::make_unique<PlanJobCache>());
  const nlohmann::json defaults = manifest.defaults;
  const JobFunction job_function = [&](const BatchJob& batch_job, int worker) {
    PlanJobCache& cache = *caches.at(static_cast<size_t>(worker));
    PlanJob job = load_plan_job(batch_job.file, defaults, &cache);
    job.name = batch_job.name;  // unique within the batch: names the output files
    const PlanJobReport r = run_plan_job(job, trajectories.string(), &cache);
    JobOutcome outcome;
    outcome.status = r.status;
    outcome.message = r.message;
    outcome.result = r.json;
    return outcome;
  };
  BatchOptions options;
  options.out_dir = o.out;
  options.threads = threads;
  options.resume = !o.no_resume;
  options.success_statuses = {"solved"};
  const BatchSummary summary = run_batch(manifest.jobs, job_function, options);

  // The table, from the merged results (resumed jobs included).
  std::vector<nlohmann::json> rows;
  {
    std::ifstream in(summary.results_jsonl);
    std::string line;
    while (std::getline(in, line))
      if (!line.empty()) rows.push_back(nlohmann::json::parse(line));
  }
  // Under MPI every rank has run its share; rank 0 alone reports the merged batch.
  if (summary.ranks > 1 && summary.scale_out.find("mpi") != std::string::npos && summary.rank != 0)
    return summary.failed == 0 ? 0 : 1;
  int merged_solved = 0;
  for (const auto& r : rows) merged_solved += r.value("status", std::string()) == "solved";
  const int merged_failed = static_cast<int>(rows.size()) - merged_solved;
  if (o.json) {
    nlohmann::json jobs = nlohmann::json::array();
    for (const auto& r : rows) jobs.push_back(r);
    nlohmann::json out{{"manifest", manifest.path},
                       {"out", o.out},
                       {"total", summary.total},
                       {"completed", summary.completed},
                       {"skipped", summary.skipped},
                       {"succeeded", summary.succeeded},
                       {"failed", summary.failed},
                       {"wall_s", summary.wall_s},
                       {"threads", threads},
                       {"results_jsonl", summary.results_jsonl},
                       {"summary_csv", summary.summary_csv},
                       {"jobs", jobs}};
    std::cout << out.dump(2) << "\n";
    return summary.failed == 0 ? 0 : 1;
  }
  std::printf("\n%-24s %-16s %12s %11s %13s %11s %9s\n", "job", "status", "planning ms",
              "path [rad]", "clearance mm", "duration s", "total ms");
  for (const auto& r : rows) {
    const nlohmann::json result = r.value("result", nlohmann::json::object());
    const std::string status = r.value("status", std::string("?"));
    const bool solved = status == "solved";
    const std::string path = solved ? cell(result, "path_length", 1.0, 3) : "-";
    const std::string duration = solved ? cell(result, "duration_s", 1.0, 3) : "-";
    std::printf("%-24s %-16s %12s %11s %13s %11s %9s\n", r.value("name", std::string("?")).c_str(),
                status.c_str(), cell(result, "planning_time_s", 1e3, 2).c_str(), path.c_str(),
                cell(result, "min_clearance_m", 1e3, 1).c_str(), duration.c_str(),
                cell(result, "total_time_s", 1e3, 0).c_str());
    if (status != "solved") std::printf("  %s\n", r.value("message", std::string()).c_str());
  }
  std::printf(
      "\nbatch: %d jobs, %zu in the results, %d solved, %d failed (this %s: %d run now, %d "
      "resumed, %.2f s wall on %d threads)\n",
      summary.total, rows.size(), merged_solved, merged_failed,
      summary.ranks > 1 ? ("rank of " + std::to_string(summary.ranks)).c_str() : "run",
      summary.completed, summary.skipped, summary.wall_s, threads);
  std::printf("  trajectories: %s/\n  results: %s, %s\n", trajectories.string().c_str(),
              summary.results_jsonl.c_str(), summary.summary_csv.c_str());
  return summary.failed == 0 ? 0 : 1;
}

}  // namespace

Runner register_batch(CLI::App& app) {
  auto o = std::make_shared<BatchCliOptions>();
  CLI::App* cmd = app.add_subcommand(
      "batch", "run a manifest of plan jobs on worker threads (resumable), then summarise");
  cmd->add_option("manifest", o->manifest, "batch manifest YAML (defaults:, jobs: [...])")
      ->required();
  cmd->add_option("--out,-o", o->out,
                  "output folder: trajectories/, results/, results.jsonl, summary.csv/json")
      ->required();
  cmd->add_option("--threads,-j", o->threads, "worker threads (0: one per core)")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  cmd->add_flag("--no-resume", o->no_resume, "rerun jobs that already have a result");
  cmd->add_flag("--json", o->json, "print exactly one JSON object (summary + one row per job)");
  return [o] { return run_batch_command(*o); };
}

}  // namespace trajcal::cli
