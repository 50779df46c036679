// Runs run_batch over 10 synthetic jobs writing to argv[1]; started by test_batch_runner under
// `mpirun -np 2`. Prints one JSON line per rank on stdout with what run_batch reported.
#include <chrono>
#include <cstdio>
#include <exception>
#include <iostream>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

#include "apps/batch_runner.hpp"

// Under TRAJCAL_SANITIZE, LeakSanitizer would fail the probe for OpenMPI's own allocations that
// MPI_Finalize never frees; without AddressSanitizer this hook is simply unused.
extern "C" const char* __asan_default_options() {
  return "detect_leaks=0";
}

int main(int argc, char** argv) {
  if (argc != 2) {
    std::cerr << "usage: mpi_batch_probe OUT_DIR\n";
    return 2;
  }
  std::vector<trajcal::BatchJob> jobs;
  for (int i = 0; i < 10; ++i) {
    char name[32];
    std::snprintf(name, sizeof name, "job-%02d", i);
    jobs.push_back({name, "synthetic"});
  }
  trajcal::BatchOptions options;
  options.out_dir = argv[1];
  options.threads = 2;
  options.progress = trajcal::BatchOptions::Progress::Lines;
  try {
    const trajcal::BatchSummary s = trajcal::run_batch(
        jobs,
        [](const trajcal::BatchJob& job, int worker) {
          std::this_thread::sleep_for(std::chrono::milliseconds(20));
          return trajcal::JobOutcome{"solved", "", {{"job", job.name}, {"worker", worker}}};
        },
        options);
    const nlohmann::json line = {{"rank", s.rank},           {"ranks", s.ranks},
                                 {"scale_out", s.scale_out}, {"assigned", s.assigned},
                                 {"completed", s.completed}, {"merged", s.merged}};
    std::cout << line.dump() << std::endl;
  } catch (const std::exception& e) {
    std::cerr << "mpi_batch_probe: error: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
