#pragma once
// Shared by the benchmark binaries: a console reporter that also keeps each benchmark's
// per-iteration real time, so a summary can print ours beside the baseline with the ratio.
#include <benchmark/benchmark.h>

#include <map>
#include <optional>
#include <string>
#include <vector>

namespace trajcal::bench {

class CollectingReporter : public benchmark::ConsoleReporter {
 public:
  void ReportRuns(const std::vector<Run>& runs) override {
    for (const Run& run : runs) {
      if (run.error_occurred) continue;
      const double ns =
          run.GetAdjustedRealTime() * 1e9 / benchmark::GetTimeUnitMultiplier(run.time_unit);
      const std::string name = run.run_name.function_name;
      if (run.run_type == Run::RT_Aggregate) {
        if (run.aggregate_name == "median") median_[name] = ns;
      } else if (!best_.count(name) || ns < best_[name]) {
        best_[name] = ns;
      }
    }
    ConsoleReporter::ReportRuns(runs);
  }
  // Median over repetitions when there were any, else the single run.
  std::optional<double> ns(const std::string& name) const {
    if (auto it = median_.find(name); it != median_.end()) return it->second;
    if (auto it = best_.find(name); it != best_.end()) return it->second;
    return std::nullopt;
  }

 private:
  std::map<std::string, double> best_, median_;
};

}  // namespace trajcal::bench
