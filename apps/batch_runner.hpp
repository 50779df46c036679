#pragma once
// Generic batch-job runner behind `trajcal batch MANIFEST.yaml --out DIR [--threads N]`.
//
// A manifest lists jobs (one file each); run_batch() calls a job function for every job on a
// pool of worker threads, writes one result file per job as it completes (temp file + rename,
// so a result file that exists is complete), skips jobs whose result file already exists
// (resume), prints progress, and at the end rebuilds the merged outputs DIR/results.jsonl,
// DIR/summary.csv and DIR/summary.json. The runner knows nothing about what a job does.
//
// Scale-out: the jobs are split over "ranks" (job i belongs to rank i % ranks). The rank comes
// from BatchOptions, else from MPI when the process was started by mpirun/srun (environment
// OMPI_COMM_WORLD_SIZE, PMIX_RANK or PMI_SIZE; only then is MPI initialised, unless the program
// did, and then finalised before run_batch returns; after all ranks are done rank 0 merges),
// else from a SLURM job array (SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN over
// SLURM_ARRAY_TASK_COUNT; no communication: every task merges what is on disk when it finishes,
// so the last one to finish leaves the complete merge), else rank 0 of 1. mpirun inside each
// task of a job array splits both ways (ranks = array tasks x MPI ranks).
//
// Output layout (DIR = BatchOptions::out_dir):
//   DIR/results/NAME.json     one JSON object per job:
//                             {"name","file","status","message","time_s","rank","result":{...}}
//   DIR/results.rank-R.jsonl  the same objects, one line each, appended as jobs complete (a log)
//   DIR/results.jsonl         merged: one line per job present, in manifest order
//   DIR/summary.csv           merged: name,status,time_s,message + the scalar fields of
//                             "result" (union over jobs, sorted; a key clashing with a fixed
//                             column is named "result.KEY"); RFC 4180 quoting
//   DIR/summary.json          merged: {"total","present","complete","missing":[...],
//                             "statuses":{status: count}}
#include <functional>
#include <iosfwd>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace trajcal {

// One job: `name` is unique within a batch and file-system safe (letters, digits, '.', '_',
// '-', not starting with '.'; at most 128 characters); it names DIR/results/NAME.json.
// `file` is the job's input file, resolved against the manifest's folder.
struct BatchJob {
  std::string name;
  std::string file;
};

// A parsed manifest:
//
//   defaults:                  # optional mapping, handed to the job function untouched
//     time_limit_s: 5
//   jobs:                      # non-empty list
//     - jobs/pick.yaml         # a path relative to the manifest (name: its stem, "pick")
//     - {file: jobs/place.yaml, name: place-2}
struct BatchManifest {
  std::string path;  // the manifest file as given
  std::vector<BatchJob> jobs;
  nlohmann::json defaults;  // JSON object (empty when absent); YAML scalars typed as in YAML
};

// Throws trajcal::Error "MANIFEST:LINE: ..." naming the offending entry: unreadable file,
// invalid YAML, unknown keys, no or empty `jobs:`, an entry that is neither a path nor a
// {file, name} map, a job file that does not exist, an unsafe or duplicate name.
BatchManifest load_batch_manifest(const std::string& path);

// What a job function reports. `status` is free text ("solved", "failed", "invalid", ...);
// the ones listed in BatchOptions::success_statuses count as succeeded, every other one as
// failed. `result` should be a JSON object (null is stored as {}, any other value as
// {"value": ...}); its scalar fields become columns of summary.csv.
struct JobOutcome {
  std::string status;
  std::string message;
  nlohmann::json result;
};

// Called concurrently from the worker threads; worker_index is 0..threads-1 and stable for a
// thread (so a job function can keep one planner setup per worker). A std::exception thrown
// from it is recorded as status "error" with the exception's message; the batch continues.
using JobFunction = std::function<JobOutcome(const BatchJob& job, int worker_index)>;

struct BatchOptions {
  std::string out_dir;  // created (with parents) when missing
  int threads = 1;      // worker threads; 0 = std::thread::hardware_concurrency()
  bool resume = true;   // skip jobs whose DIR/results/NAME.json exists and parses
  enum class Progress {
    Auto,   // Bar when the stream is std::cerr/std::clog/std::cout on a terminal, else Lines
    Bar,    // one line redrawn with '\r': "[=====>    ] 37/120 jobs, 2 failed, 12.3 s, ETA 27 s"
    Lines,  // "batch: 37/120 done (2 failed), 12.3 s, ETA 27 s", at most ~1 per second + last
    None,
  };
  Progress progress = Progress::Auto;
  std::ostream* progress_stream = nullptr;  // nullptr = std::cerr
  // (With ranks > 1 the lines start "batch[rank R of N]: ". The last line names the merge.)
  // This process's share: both -1 = detect (MPI, then SLURM array, then 0 of 1); otherwise
  // 0 <= rank < ranks, and MPI is never touched.
  int rank = -1;
  int ranks = -1;
  std::vector<std::string> success_statuses = {"solved", "ok"};
};

struct BatchSummary {
  // Counts for this rank's share (succeeded + failed == completed + skipped).
  int total = 0;      // jobs in the whole batch
  int assigned = 0;   // jobs of this rank
  int skipped = 0;    // already had a result file (resume)
  int completed = 0;  // run by this call
  int succeeded = 0;  // status in success_statuses (run now or resumed)
  int failed = 0;     // any other status, including "error"
  double wall_s = 0;  // wall-clock time of run_batch
  // The merge (the whole batch): how many of `total` jobs have a result in results.jsonl.
  // Under SLURM it counts what was on disk when this task merged; under MPI every rank gets
  // rank 0's count (-1 when rank 0 failed).
  int merged = 0;
  int rank = 0, ranks = 1;
  std::string scale_out;  // "single", "options", "mpi", "slurm" or "mpi+slurm"
  std::string results_jsonl, summary_csv, summary_json;  // paths of the merged outputs
};

// Runs this rank's share of `jobs`. Throws trajcal::Error for an invalid job list (unsafe or
// duplicate names) or options, an out_dir that cannot be created, results that cannot be
// written, or inconsistent SLURM/MPI environment variables. Job failures never throw.
BatchSummary run_batch(const std::vector<BatchJob>& jobs, const JobFunction& job_function,
                       const BatchOptions& options);

}  // namespace trajcal
