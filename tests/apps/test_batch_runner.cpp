// Batch runner (apps/batch_runner.hpp): manifest parsing and its error messages, the worker
// pool, atomic per-job results and resume, the merged outputs (results.jsonl, summary.csv),
// progress output, SLURM-array and explicit rank splits, and a real 2-rank run under mpirun.
#include "apps/batch_runner.hpp"

#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "tests/support/temp_dir.hpp"

namespace fs = std::filesystem;
using nlohmann::json;
using trajcal::BatchJob;
using trajcal::BatchOptions;
using trajcal::BatchSummary;
using trajcal::JobOutcome;
using trajcal::test::error_message_of;
using trajcal::test::has_file_line;
using trajcal::test::TempDir;

namespace {

// Variables run_batch reads to find its rank: unset for every test (restored afterwards), so
// a test never initialises MPI nor splits jobs by accident, whatever the environment.
const char* const kRankVariables[] = {"OMPI_COMM_WORLD_SIZE",
                                      "PMIX_RANK",
                                      "PMI_SIZE",
                                      "SLURM_ARRAY_TASK_ID",
                                      "SLURM_ARRAY_TASK_MIN",
                                      "SLURM_ARRAY_TASK_MAX",
                                      "SLURM_ARRAY_TASK_COUNT",
                                      "SLURM_ARRAY_TASK_STEP"};

class BatchRunner : public ::testing::Test {
 protected:
  void SetUp() override {
    for (const char* name : kRankVariables) {
      if (const char* value = std::getenv(name)) saved_[name] = value;
      ::unsetenv(name);
    }
  }
  void TearDown() override {
    for (const char* name : kRankVariables) ::unsetenv(name);
    for (const auto& [name, value] : saved_) ::setenv(name.c_str(), value.c_str(), 1);
  }

 private:
  std::map<std::string, std::string> saved_;
};

std::string read_file(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

std::vector<std::string> lines_of(const std::string& text) {
  std::vector<std::string> lines;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);) lines.push_back(line);
  return lines;
}

std::vector<json> read_jsonl(const fs::path& p) {
  std::vector<json> records;
  for (const std::string& line : lines_of(read_file(p))) records.push_back(json::parse(line));
  return records;
}

std::vector<std::string> names_in(const std::vector<json>& records) {
  std::vector<std::string> names;
  for (const json& r : records) names.push_back(r.at("name").get<std::string>());
  return names;
}

std::vector<BatchJob> make_jobs(int n) {
  std::vector<BatchJob> jobs;
  for (int i = 0; i < n; ++i) {
    char name[32];
    std::snprintf(name, sizeof name, "job-%02d", i);
    jobs.push_back({name, std::string("jobs/") + name + ".yaml"});
  }
  return jobs;
}

std::vector<std::string> names_of(const std::vector<BatchJob>& jobs) {
  std::vector<std::string> names;
  for (const BatchJob& j : jobs) names.push_back(j.name);
  return names;
}

BatchOptions quiet(const fs::path& out, int threads = 1) {
  BatchOptions o;
  o.out_dir = out.string();
  o.threads = threads;
  o.progress = BatchOptions::Progress::None;
  return o;
}

// Index of a job named "job-NN".
int index_of(const BatchJob& job) {
  return std::stoi(job.name.substr(4));
}

// Calls per job, counted with atomics (the function is called from several threads).
struct CallCounter {
  explicit CallCounter(int n) : calls(new std::atomic<int>[n]), n(n) {
    for (int i = 0; i < n; ++i) calls[i] = 0;
  }
  std::unique_ptr<std::atomic<int>[]> calls;
  int n;
  std::atomic<int> total{0};
  trajcal::JobFunction function() {
    return [this](const BatchJob& job, int) {
      ++calls[index_of(job)];
      ++total;
      return JobOutcome{"solved", "", {{"index", index_of(job)}}};
    };
  }
};

// RFC 4180 rows (quoted fields may hold commas, quotes and newlines).
std::vector<std::vector<std::string>> parse_csv(const std::string& text) {
  std::vector<std::vector<std::string>> rows;
  std::vector<std::string> row;
  std::string field;
  bool quoted = false, in_field = false;
  for (size_t i = 0; i < text.size(); ++i) {
    const char c = text[i];
    if (quoted) {
      if (c == '"' && i + 1 < text.size() && text[i + 1] == '"') {
        field += '"';
        ++i;
      } else if (c == '"') {
        quoted = false;
      } else {
        field += c;
      }
    } else if (c == '"') {
      quoted = in_field = true;
    } else if (c == ',') {
      row.push_back(field);
      field.clear();
    } else if (c == '\n') {
      row.push_back(field);
      rows.push_back(row);
      row.clear();
      field.clear();
      in_field = false;
    } else {
      field += c;
      in_field = true;
    }
  }
  if (in_field || !row.empty()) {
    row.push_back(field);
    rows.push_back(row);
  }
  return rows;
}

}  // namespace

// ---------------------------------------------------------------------------------------
// Manifest

TEST_F(BatchRunner, ManifestPathsMapsAndDefaults) {
  TempDir dir("trajcal-batch");
  dir.write("jobs/pick.yaml", "x: 1\n");
  dir.write("jobs/place.yaml", "x: 2\n");
  dir.write("jobs/odd name!.yaml", "x: 3\n");
  const std::string path = dir.write("batch.yaml",
                                     "defaults:\n"
                                     "  time_limit_s: 5\n"
                                     "  tolerance: 1.5e-3\n"
                                     "  planner: RRTConnect\n"
                                     "  label: '42'\n"
                                     "  simplify: true\n"
                                     "  seed: ~\n"
                                     "  weights: [1, 2.5]\n"
                                     "jobs:\n"
                                     "  - jobs/pick.yaml\n"
                                     "  - {file: jobs/place.yaml, name: place-2}\n"
                                     "  - file: jobs/odd name!.yaml\n");
  const trajcal::BatchManifest m = trajcal::load_batch_manifest(path);
  EXPECT_EQ(m.path, path);
  ASSERT_EQ(m.jobs.size(), 3u);
  EXPECT_EQ(m.jobs[0].name, "pick");
  EXPECT_EQ(m.jobs[1].name, "place-2");
  EXPECT_EQ(m.jobs[2].name, "odd_name_");  // the stem made file-system safe
  EXPECT_EQ(fs::path(m.jobs[0].file), (dir.path() / "jobs/pick.yaml").lexically_normal());
  EXPECT_EQ(fs::path(m.jobs[1].file), (dir.path() / "jobs/place.yaml").lexically_normal());
  EXPECT_TRUE(fs::exists(m.jobs[2].file));
  EXPECT_EQ(m.defaults.at("time_limit_s"), 5);
  EXPECT_TRUE(m.defaults.at("time_limit_s").is_number_integer());
  EXPECT_DOUBLE_EQ(m.defaults.at("tolerance").get<double>(), 1.5e-3);
  EXPECT_EQ(m.defaults.at("planner"), "RRTConnect");
  EXPECT_EQ(m.defaults.at("label"), "42");  // quoted: stays a string
  EXPECT_EQ(m.defaults.at("simplify"), true);
  EXPECT_TRUE(m.defaults.at("seed").is_null());
  EXPECT_EQ(m.defaults.at("weights"), json::parse("[1, 2.5]"));
}

TEST_F(BatchRunner, ManifestWithoutDefaultsHasEmptyObject) {
  TempDir dir("trajcal-batch");
  dir.write("a.yaml", "");
  const auto m = trajcal::load_batch_manifest(dir.write("m.yaml", "jobs: [a.yaml]\n"));
  ASSERT_EQ(m.jobs.size(), 1u);
  EXPECT_EQ(m.jobs[0].name, "a");
  EXPECT_TRUE(m.defaults.is_object());
  EXPECT_TRUE(m.defaults.empty());
}

TEST_F(BatchRunner, ManifestErrorsNameFileLineAndEntry) {
  TempDir dir("trajcal-batch");
  dir.write("a.yaml", "");
  dir.write("sub/a.yaml", "");
  fs::create_directories(dir.path() / "adir");
  struct Case {
    const char* text;
    const char* needle;
    int line;  // expected line, 0: any file:line
  };
  const Case cases[] = {
      {"jobs: [a.yaml\n", "invalid YAML", 0},
      {"", "empty batch manifest", 1},
      {"- a.yaml\n", "a batch manifest is a mapping with a 'jobs:' list", 1},
      {"jobs: [a.yaml]\njob: [a.yaml]\n", "unknown key 'job'", 2},
      {"defaults: {t: 1}\n", "missing 'jobs:' list", 1},
      {"jobs: []\n", "'jobs' is empty", 1},
      {"jobs:\n", "'jobs' is empty", 0},
      {"jobs: a.yaml\n", "'jobs' must be a list of job files", 1},
      {"defaults: 3\njobs: [a.yaml]\n", "'defaults' must be a mapping", 1},
      {"jobs:\n  - a.yaml\n  - [a.yaml]\n",
       "job 2: expected a file path or a mapping {file: PATH, name: NAME}", 3},
      {"jobs:\n  - {name: x}\n", "job 1: missing 'file'", 2},
      {"jobs:\n  - {fiel: a.yaml}\n", "job 1: unknown key 'fiel'", 2},
      {"jobs:\n  - {file: ''}\n", "job 1: 'file' must be a non-empty path", 2},
      {"jobs:\n  - a.yaml\n  - nothere.yaml\n", "job 2 ('nothere.yaml'): file not found", 3},
      {"jobs:\n  - adir\n", "job 1 ('adir'): is a directory", 2},
      {"jobs:\n  - {file: a.yaml, name: a/b}\n",
       "job 1 ('a.yaml'): name 'a/b' is not file-system safe", 2},
      {"jobs:\n  - {file: a.yaml, name: .hidden}\n", "name '.hidden' is not file-system safe", 2},
      {"jobs:\n  - a.yaml\n  - sub/a.yaml\n", "job 2 ('sub/a.yaml'): duplicate job name 'a' (job 1",
       3},
      {"jobs:\n  - {file: a.yaml, name: x}\n  - file: sub/a.yaml\n    name: x\n",
       "duplicate job name 'x'", 4},
  };
  int n = 0;
  for (const Case& c : cases) {
    const std::string name = "bad" + std::to_string(n++) + ".yaml";
    const std::string path = dir.write(name, c.text);
    SCOPED_TRACE(c.text);
    const std::string message = error_message_of([&] { trajcal::load_batch_manifest(path); });
    EXPECT_NE(message.find(c.needle), std::string::npos) << message;
    EXPECT_TRUE(has_file_line(message, path)) << message;
    if (c.line > 0) {
      EXPECT_EQ(message.rfind(path + ":" + std::to_string(c.line) + ": ", 0), 0u) << message;
    }
  }
  const std::string missing = (dir.path() / "none.yaml").string();
  EXPECT_EQ(error_message_of([&] { trajcal::load_batch_manifest(missing); }),
            missing + ": cannot open batch manifest");
  EXPECT_NE(error_message_of([&] {
              trajcal::load_batch_manifest(dir.path().string());
            }).find("is a directory"),
            std::string::npos);
}

// ---------------------------------------------------------------------------------------
// Pool, results, merge

class BatchRunnerThreads : public BatchRunner, public ::testing::WithParamInterface<int> {};

TEST_P(BatchRunnerThreads, EachJobRunsOnceAndMergeIsInManifestOrder) {
  const int threads = GetParam();
  TempDir dir("trajcal-batch");
  const auto jobs = make_jobs(40);
  CallCounter counter(40);
  std::mutex mutex;
  std::set<int> workers;
  const BatchSummary s = trajcal::run_batch(
      jobs,
      [&](const BatchJob& job, int worker) {
        {
          std::lock_guard<std::mutex> lock(mutex);
          workers.insert(worker);
        }
        std::this_thread::sleep_for(std::chrono::milliseconds(1));
        return counter.function()(job, worker);
      },
      quiet(dir.path() / "out", threads));
  for (int i = 0; i < 40; ++i) EXPECT_EQ(counter.calls[i].load(), 1) << i;
  EXPECT_EQ(counter.total.load(), 40);
  for (int w : workers) {
    EXPECT_GE(w, 0);
    EXPECT_LT(w, threads);
  }
  EXPECT_EQ(s.total, 40);
  EXPECT_EQ(s.assigned, 40);
  EXPECT_EQ(s.completed, 40);
  EXPECT_EQ(s.skipped, 0);
  EXPECT_EQ(s.succeeded, 40);
  EXPECT_EQ(s.failed, 0);
  EXPECT_EQ(s.merged, 40);
  EXPECT_EQ(s.rank, 0);
  EXPECT_EQ(s.ranks, 1);
  EXPECT_EQ(s.scale_out, "single");
  EXPECT_GT(s.wall_s, 0);

  const fs::path out = dir.path() / "out";
  EXPECT_EQ(s.results_jsonl, (out / "results.jsonl").string());
  EXPECT_EQ(s.summary_csv, (out / "summary.csv").string());
  const auto merged = read_jsonl(out / "results.jsonl");
  EXPECT_EQ(names_in(merged), names_of(jobs));
  for (const json& r : merged) {
    EXPECT_EQ(r.at("status"), "solved");
    EXPECT_EQ(r.at("rank"), 0);
    EXPECT_EQ(r.at("file"), "jobs/" + r.at("name").get<std::string>() + ".yaml");
    EXPECT_GE(r.at("time_s").get<double>(), 0.0);
    EXPECT_EQ(r.at("result").at("index"), std::stoi(r.at("name").get<std::string>().substr(4)));
  }
  // The per-job file holds the same record; the rank log has one line per completed job.
  EXPECT_EQ(json::parse(read_file(out / "results" / "job-07.json")), merged[7]);
  const auto log = read_jsonl(out / "results.rank-0.jsonl");
  EXPECT_EQ(log.size(), 40u);
  std::set<std::string> logged;
  for (const auto& name : names_in(log)) logged.insert(name);
  EXPECT_EQ(logged.size(), 40u);
  // No temp files are left behind.
  for (const auto& entry : fs::directory_iterator(out / "results"))
    EXPECT_NE(entry.path().filename().string()[0], '.') << entry.path();
  const json summary = json::parse(read_file(out / "summary.json"));
  EXPECT_EQ(summary.at("total"), 40);
  EXPECT_EQ(summary.at("present"), 40);
  EXPECT_EQ(summary.at("complete"), true);
  EXPECT_EQ(summary.at("statuses").at("solved"), 40);
  EXPECT_TRUE(summary.at("missing").empty());
}

INSTANTIATE_TEST_SUITE_P(Threads, BatchRunnerThreads, ::testing::Values(1, 4));

TEST_F(BatchRunner, ThrowingJobIsRecordedAsErrorOthersContinue) {
  TempDir dir("trajcal-batch");
  const auto jobs = make_jobs(12);
  std::atomic<int> calls{0};
  const BatchSummary s = trajcal::run_batch(
      jobs,
      [&](const BatchJob& job, int) -> JobOutcome {
        ++calls;
        if (index_of(job) == 3) throw std::runtime_error("planner exploded");
        if (index_of(job) == 5) throw 42;  // not a std::exception
        if (index_of(job) == 8) return {"failed", "no path in 5 s", {{"planning_time_s", 5.0}}};
        if (index_of(job) == 9) return {"", "", 7};
        return {"solved", "", nullptr};
      },
      quiet(dir.path(), 3));
  EXPECT_EQ(calls.load(), 12);
  EXPECT_EQ(s.completed, 12);
  EXPECT_EQ(s.succeeded, 8);
  EXPECT_EQ(s.failed, 4);
  const auto merged = read_jsonl(dir.path() / "results.jsonl");
  ASSERT_EQ(merged.size(), 12u);
  EXPECT_EQ(merged[3].at("status"), "error");
  EXPECT_EQ(merged[3].at("message"), "planner exploded");
  EXPECT_EQ(merged[3].at("result"), json::object());
  EXPECT_EQ(merged[5].at("status"), "error");
  EXPECT_NE(merged[5].at("message").get<std::string>().find("unknown exception"),
            std::string::npos);
  EXPECT_EQ(merged[8].at("status"), "failed");
  EXPECT_EQ(merged[8].at("message"), "no path in 5 s");
  EXPECT_EQ(merged[9].at("status"), "error");
  EXPECT_NE(merged[9].at("message").get<std::string>().find("no status"), std::string::npos);
  EXPECT_EQ(merged[9].at("result"), json({{"value", 7}}));
  EXPECT_EQ(merged[0].at("status"), "solved");
  EXPECT_EQ(merged[0].at("result"), json::object());
}

TEST_F(BatchRunner, ResumeSkipsCompletedJobsAndRerunsDeletedOnes) {
  TempDir dir("trajcal-batch");
  const auto jobs = make_jobs(10);
  {
    CallCounter counter(10);
    const auto s = trajcal::run_batch(jobs, counter.function(), quiet(dir.path(), 2));
    EXPECT_EQ(counter.total.load(), 10);
    EXPECT_EQ(s.completed, 10);
  }
  {
    CallCounter counter(10);
    const auto s = trajcal::run_batch(jobs, counter.function(), quiet(dir.path(), 2));
    EXPECT_EQ(counter.total.load(), 0);
    EXPECT_EQ(s.skipped, 10);
    EXPECT_EQ(s.completed, 0);
    EXPECT_EQ(s.succeeded, 10);
    EXPECT_EQ(s.merged, 10);
  }
  fs::remove(dir.path() / "results" / "job-04.json");
  {
    CallCounter counter(10);
    const auto s = trajcal::run_batch(jobs, counter.function(), quiet(dir.path(), 2));
    EXPECT_EQ(counter.total.load(), 1);
    EXPECT_EQ(counter.calls[4].load(), 1);
    EXPECT_EQ(s.skipped, 9);
    EXPECT_EQ(s.completed, 1);
    EXPECT_EQ(names_in(read_jsonl(dir.path() / "results.jsonl")), names_of(jobs));
  }
  {  // resume off: everything again
    CallCounter counter(10);
    BatchOptions o = quiet(dir.path(), 2);
    o.resume = false;
    const auto s = trajcal::run_batch(jobs, counter.function(), o);
    EXPECT_EQ(counter.total.load(), 10);
    EXPECT_EQ(s.skipped, 0);
  }
  // The rank log is a log: 10 + 0 + 1 + 10 lines.
  EXPECT_EQ(read_jsonl(dir.path() / "results.rank-0.jsonl").size(), 21u);
}

TEST_F(BatchRunner, HalfWrittenFilesNeverCountAsResults) {
  TempDir dir("trajcal-batch");
  const auto jobs = make_jobs(6);
  {
    CallCounter counter(6);
    trajcal::run_batch(jobs, counter.function(), quiet(dir.path()));
  }
  // A crash mid-write leaves a temp file; a hand-truncated result does not parse; a result
  // file of another job (wrong name inside) does not count either.
  fs::remove(dir.path() / "results" / "job-01.json");
  dir.write("results/.job-01.json.tmp-1234-1-deadbeef", "{\"name\": \"job-01\", \"sta");
  dir.write("results/job-02.json", "{\"name\": \"job-02\", \"status\": \"sol");
  fs::copy_file(dir.path() / "results" / "job-05.json", dir.path() / "results" / "job-03.json",
                fs::copy_options::overwrite_existing);
  CallCounter counter(6);
  const auto s = trajcal::run_batch(jobs, counter.function(), quiet(dir.path()));
  EXPECT_EQ(counter.total.load(), 3);
  EXPECT_EQ(counter.calls[1].load(), 1);
  EXPECT_EQ(counter.calls[2].load(), 1);
  EXPECT_EQ(counter.calls[3].load(), 1);
  EXPECT_EQ(s.skipped, 3);
  const auto merged = read_jsonl(dir.path() / "results.jsonl");
  EXPECT_EQ(names_in(merged), names_of(jobs));
  EXPECT_EQ(merged[3].at("result").at("index"), 3);
}

TEST_F(BatchRunner, MergeCountsOnlyPresentJobs) {
  TempDir dir("trajcal-batch");
  const auto jobs = make_jobs(6);
  BatchOptions o = quiet(dir.path());
  o.rank = 0;
  o.ranks = 2;  // runs jobs 0, 2, 4 only
  CallCounter counter(6);
  const auto s = trajcal::run_batch(jobs, counter.function(), o);
  EXPECT_EQ(s.assigned, 3);
  EXPECT_EQ(s.merged, 3);
  EXPECT_EQ(s.scale_out, "options");
  EXPECT_EQ(names_in(read_jsonl(dir.path() / "results.jsonl")),
            (std::vector<std::string>{"job-00", "job-02", "job-04"}));
  const json summary = json::parse(read_file(dir.path() / "summary.json"));
  EXPECT_EQ(summary.at("total"), 6);
  EXPECT_EQ(summary.at("present"), 3);
  EXPECT_EQ(summary.at("complete"), false);
  EXPECT_EQ(summary.at("missing"), json({"job-01", "job-03", "job-05"}));
  // Rank 1 of 2 runs the rest; its merge is complete.
  o.rank = 1;
  const auto s1 = trajcal::run_batch(jobs, counter.function(), o);
  EXPECT_EQ(s1.merged, 6);
  for (int i = 0; i < 6; ++i) EXPECT_EQ(counter.calls[i].load(), 1) << i;
  EXPECT_EQ(read_jsonl(dir.path() / "results.rank-1.jsonl").size(), 3u);
}

TEST_F(BatchRunner, SummaryCsvColumnsAndQuoting) {
  TempDir dir("trajcal-batch");
  const std::vector<BatchJob> jobs = {{"a", "a.yaml"}, {"b", "b.yaml"}, {"c", "c.yaml"}};
  trajcal::run_batch(
      jobs,
      [](const BatchJob& job, int) -> JobOutcome {
        if (job.name == "a")
          return {"solved",
                  "",
                  {{"planning_time_s", 0.25},
                   {"path_length", 1.5},
                   {"planner", "RRT, connect"},
                   {"simplified", true},
                   {"stats", {{"nodes", 12}}},  // not a scalar: no column
                   {"waypoints", {1, 2, 3}}}};
        if (job.name == "b")
          return {"failed",
                  "said \"no\", twice\nthen stopped",
                  {{"planning_time_s", 5}, {"status", "timeout"}, {"note", " padded "}}};
        return {"invalid", "bad scene", nullptr};
      },
      quiet(dir.path()));
  const std::string text = read_file(dir.path() / "summary.csv");
  const auto rows = parse_csv(text);
  ASSERT_EQ(rows.size(), 4u) << text;
  EXPECT_EQ(rows[0], (std::vector<std::string>{"name", "status", "time_s", "message", "note",
                                               "path_length", "planner", "planning_time_s",
                                               "result.status", "simplified"}));
  for (const auto& row : rows) EXPECT_EQ(row.size(), rows[0].size()) << text;
  EXPECT_EQ(rows[1][0], "a");
  EXPECT_EQ(rows[1][1], "solved");
  EXPECT_GE(std::stod(rows[1][2]), 0.0);
  EXPECT_EQ(rows[1][3], "");
  EXPECT_EQ(rows[1][4], "");
  EXPECT_EQ(rows[1][5], "1.5");
  EXPECT_EQ(rows[1][6], "RRT, connect");
  EXPECT_EQ(rows[1][7], "0.25");
  EXPECT_EQ(rows[1][8], "");
  EXPECT_EQ(rows[1][9], "true");
  EXPECT_EQ(rows[2][1], "failed");
  EXPECT_EQ(rows[2][3], "said \"no\", twice\nthen stopped");
  EXPECT_EQ(rows[2][4], " padded ");
  EXPECT_EQ(rows[2][7], "5");
  EXPECT_EQ(rows[2][8], "timeout");
  EXPECT_EQ(rows[3][1], "invalid");
  EXPECT_EQ(rows[3][3], "bad scene");
  // The raw text: quoted only where needed, quotes doubled.
  EXPECT_NE(text.find(",\"RRT, connect\","), std::string::npos) << text;
  EXPECT_NE(text.find(",\"said \"\"no\"\", twice\nthen stopped\","), std::string::npos) << text;
  EXPECT_NE(text.find(",bad scene,"), std::string::npos) << text;
}

// ---------------------------------------------------------------------------------------
// Progress

TEST_F(BatchRunner, ProgressLinesGoToTheStream) {
  TempDir dir("trajcal-batch");
  std::ostringstream progress;
  BatchOptions o = quiet(dir.path(), 1);
  o.progress = BatchOptions::Progress::Lines;
  o.progress_stream = &progress;
  const auto jobs = make_jobs(6);
  trajcal::run_batch(
      jobs,
      [](const BatchJob& job, int) {
        std::this_thread::sleep_for(std::chrono::milliseconds(220));
        return JobOutcome{index_of(job) == 2 ? "failed" : "solved", "", nullptr};
      },
      o);
  const auto lines = lines_of(progress.str());
  ASSERT_GE(lines.size(), 3u) << progress.str();
  EXPECT_LE(lines.size(), 5u) << progress.str();  // ~1.3 s: start, <= 2 updates, end, merge
  for (const auto& line : lines) EXPECT_EQ(line.rfind("batch: ", 0), 0u) << line;
  EXPECT_NE(lines.front().find("6 jobs"), std::string::npos) << lines.front();
  bool update = false;
  for (size_t i = 1; i + 2 < lines.size(); ++i)
    update = update || (lines[i].find(" done (") != std::string::npos &&
                        lines[i].find("ETA") != std::string::npos);
  EXPECT_TRUE(update) << progress.str();
  EXPECT_NE(lines[lines.size() - 2].find("6/6 done (1 failed) in "), std::string::npos)
      << progress.str();
  EXPECT_NE(lines.back().find("merged 6 of 6 jobs"), std::string::npos) << progress.str();
  EXPECT_EQ(progress.str().find('\r'), std::string::npos);
}

TEST_F(BatchRunner, ProgressBarRedrawsOneLine) {
  TempDir dir("trajcal-batch");
  std::ostringstream progress;
  BatchOptions o = quiet(dir.path(), 2);
  o.progress = BatchOptions::Progress::Bar;
  o.progress_stream = &progress;
  CallCounter counter(8);
  trajcal::run_batch(make_jobs(8), counter.function(), o);
  const std::string text = progress.str();
  EXPECT_EQ(text.front(), '\r');
  EXPECT_NE(text.find("[==============================] 8/8 jobs, 0 failed, "), std::string::npos)
      << text;
  // Bar redraws, then exactly one newline ending it, then the merge note.
  EXPECT_EQ(lines_of(text).size(), 2u) << text;
}

TEST_F(BatchRunner, ProgressAutoIsPlainLinesOffATerminal) {
  TempDir dir("trajcal-batch");
  std::ostringstream progress;
  BatchOptions o = quiet(dir.path());
  o.progress = BatchOptions::Progress::Auto;
  o.progress_stream = &progress;
  CallCounter counter(2);
  trajcal::run_batch(make_jobs(2), counter.function(), o);
  EXPECT_EQ(progress.str().find('\r'), std::string::npos);
  EXPECT_EQ(progress.str().rfind("batch: 2 jobs", 0), 0u) << progress.str();
}

// ---------------------------------------------------------------------------------------
// Scale-out without communication: SLURM job arrays, explicit ranks

TEST_F(BatchRunner, SlurmArrayTasksCoverEveryJobOnceAndLastMergeIsComplete) {
  TempDir dir("trajcal-batch");
  const auto jobs = make_jobs(11);
  CallCounter counter(11);
  ::setenv("SLURM_ARRAY_TASK_MIN", "1", 1);  // --array=1-3
  ::setenv("SLURM_ARRAY_TASK_MAX", "3", 1);
  ::setenv("SLURM_ARRAY_TASK_COUNT", "3", 1);
  int present = 0;
  for (int task = 1; task <= 3; ++task) {
    ::setenv("SLURM_ARRAY_TASK_ID", std::to_string(task).c_str(), 1);
    const auto s = trajcal::run_batch(jobs, counter.function(), quiet(dir.path(), 2));
    EXPECT_EQ(s.scale_out, "slurm");
    EXPECT_EQ(s.rank, task - 1);
    EXPECT_EQ(s.ranks, 3);
    EXPECT_EQ(s.assigned, task == 3 ? 3 : 4);
    EXPECT_EQ(s.completed, s.assigned);
    present += s.assigned;
    EXPECT_EQ(s.merged, present);
    const auto merged = read_jsonl(dir.path() / "results.jsonl");
    EXPECT_EQ(static_cast<int>(merged.size()), present);
    for (const json& r : merged)
      EXPECT_EQ(r.at("rank").get<int>(), std::stoi(r.at("name").get<std::string>().substr(4)) % 3);
  }
  for (int i = 0; i < 11; ++i) EXPECT_EQ(counter.calls[i].load(), 1) << i;
  EXPECT_EQ(names_in(read_jsonl(dir.path() / "results.jsonl")), names_of(jobs));
  EXPECT_EQ(json::parse(read_file(dir.path() / "summary.json")).at("complete"), true);
  EXPECT_EQ(parse_csv(read_file(dir.path() / "summary.csv")).size(), 12u);
}

// Array tasks finishing at the same time: whichever merge is renamed last has seen every
// result file (each merge looks again for missing jobs after renaming).
TEST_F(BatchRunner, ConcurrentTasksLeaveACompleteMerge) {
  for (int attempt = 0; attempt < 5; ++attempt) {
    TempDir dir("trajcal-batch");
    const auto jobs = make_jobs(30);
    CallCounter counter(30);
    std::vector<std::thread> tasks;
    for (int rank = 0; rank < 3; ++rank)
      tasks.emplace_back([&, rank] {
        BatchOptions o = quiet(dir.path(), 2);
        o.rank = rank;
        o.ranks = 3;
        trajcal::run_batch(jobs, counter.function(), o);
      });
    for (auto& t : tasks) t.join();
    EXPECT_EQ(counter.total.load(), 30);
    EXPECT_EQ(names_in(read_jsonl(dir.path() / "results.jsonl")), names_of(jobs));
    EXPECT_EQ(json::parse(read_file(dir.path() / "summary.json")).at("present"), 30);
  }
}

TEST_F(BatchRunner, SlurmCountFromMaxAndBadVariables) {
  TempDir dir("trajcal-batch");
  const auto jobs = make_jobs(4);
  CallCounter counter(4);
  ::setenv("SLURM_ARRAY_TASK_ID", "1", 1);  // --array=0-1 on an old SLURM (no COUNT)
  ::setenv("SLURM_ARRAY_TASK_MAX", "1", 1);
  const auto s = trajcal::run_batch(jobs, counter.function(), quiet(dir.path()));
  EXPECT_EQ(s.rank, 1);
  EXPECT_EQ(s.ranks, 2);
  EXPECT_EQ(counter.calls[1].load() + counter.calls[3].load(), 2);
  EXPECT_EQ(counter.total.load(), 2);

  ::setenv("SLURM_ARRAY_TASK_COUNT", "3", 1);
  ::setenv("SLURM_ARRAY_TASK_ID", "7", 1);  // --array=0,1,7: not a contiguous range
  EXPECT_NE(error_message_of([&] {
              trajcal::run_batch(jobs, counter.function(), quiet(dir.path()));
            }).find("SLURM array task 7"),
            std::string::npos);
  ::setenv("SLURM_ARRAY_TASK_ID", "x1", 1);
  EXPECT_NE(error_message_of([&] {
              trajcal::run_batch(jobs, counter.function(), quiet(dir.path()));
            }).find("SLURM_ARRAY_TASK_ID='x1' is not an integer"),
            std::string::npos);
  // Explicit ranks win over the environment.
  BatchOptions o = quiet(dir.path());
  o.rank = 0;
  o.ranks = 1;
  EXPECT_EQ(trajcal::run_batch(jobs, counter.function(), o).scale_out, "options");
}

// ---------------------------------------------------------------------------------------
// Bad arguments

TEST_F(BatchRunner, BadOptionsAndJobListsAreErrors) {
  TempDir dir("trajcal-batch");
  CallCounter counter(4);
  const auto jobs = make_jobs(4);
  const std::string blocker = dir.write("file", "not a directory");
  BatchOptions o = quiet(fs::path(blocker) / "out");
  const std::string message =
      error_message_of([&] { trajcal::run_batch(jobs, counter.function(), o); });
  EXPECT_NE(message.find("cannot create output directory '" + o.out_dir + "'"), std::string::npos)
      << message;
  EXPECT_EQ(counter.total.load(), 0);

  o = quiet(dir.path());
  o.rank = 2;
  o.ranks = 2;
  EXPECT_NE(error_message_of([&] {
              trajcal::run_batch(jobs, counter.function(), o);
            }).find("rank 2 of 2 is not valid"),
            std::string::npos);
  o = quiet(dir.path(), -1);
  EXPECT_NE(
      error_message_of([&] { trajcal::run_batch(jobs, counter.function(), o); }).find("threads"),
      std::string::npos);
  o = quiet(dir.path());
  EXPECT_NE(error_message_of([&] {
              trajcal::run_batch({{"a", "x"}, {"b", "y"}, {"a", "z"}}, counter.function(), o);
            }).find("job 3: duplicate job name 'a' (also job 1)"),
            std::string::npos);
  EXPECT_NE(error_message_of([&] {
              trajcal::run_batch({{"../evil", "x"}}, counter.function(), o);
            }).find("name '../evil' is not file-system safe"),
            std::string::npos);
  EXPECT_EQ(counter.total.load(), 0);
}

// ---------------------------------------------------------------------------------------
// MPI: tests/apps/mpi_batch_probe.cpp under `mpirun -np 2`

namespace {

std::optional<std::string> find_on_path(const std::string& program) {
  const char* path = std::getenv("PATH");
  if (!path) return std::nullopt;
  std::istringstream dirs(path);
  for (std::string d; std::getline(dirs, d, ':');) {
    const fs::path candidate = fs::path(d.empty() ? "." : d) / program;
    if (::access(candidate.c_str(), X_OK) == 0 && !fs::is_directory(candidate))
      return candidate.string();
  }
  return std::nullopt;
}

int run_shell(const std::string& command) {
  const int status = std::system(command.c_str());
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

}  // namespace

TEST_F(BatchRunner, MpiTwoRanksShareTheJobsAndRankZeroMerges) {
  const auto mpirun = find_on_path("mpirun");
  if (!mpirun) GTEST_SKIP() << "mpirun is not on PATH (install openmpi-bin)";
  TempDir dir("trajcal-batch-mpi");
  const fs::path out = dir.path() / "out";
  const std::string timeout = find_on_path("timeout") ? "timeout 60 " : "";
  // The documented CI command line first; then the container-safe variant (no ssh/rsh agent,
  // TCP loopback instead of shared memory) in case the environment breaks the first.
  const std::string variants[] = {
      timeout + *mpirun + " --oversubscribe --allow-run-as-root -np 2",
      "env OMPI_MCA_plm_rsh_agent= " + timeout + *mpirun +
          " --oversubscribe --allow-run-as-root --mca btl self,tcp -np 2",
  };
  int code = -1;
  std::string log;
  for (const std::string& launcher : variants) {
    fs::remove_all(out);
    const std::string command = launcher + " " + TRAJCAL_MPI_PROBE + " " + out.string() + " >" +
                                (dir.path() / "stdout.txt").string() + " 2>" +
                                (dir.path() / "stderr.txt").string() + " </dev/null";
    code = run_shell(command);
    log += "$ " + command + "\nexit " + std::to_string(code) + "\n" +
           read_file(dir.path() / "stdout.txt") + read_file(dir.path() / "stderr.txt");
    if (code == 0) break;
  }
  ASSERT_EQ(code, 0) << log;

  const auto merged = read_jsonl(out / "results.jsonl");
  std::vector<std::string> expected;
  for (int i = 0; i < 10; ++i) expected.push_back("job-0" + std::to_string(i));
  EXPECT_EQ(names_in(merged), expected) << log;
  std::set<int> ranks;
  for (const json& r : merged) {
    ranks.insert(r.at("rank").get<int>());
    EXPECT_EQ(r.at("rank").get<int>(), std::stoi(r.at("name").get<std::string>().substr(4)) % 2);
    EXPECT_EQ(r.at("status"), "solved");
  }
  EXPECT_EQ(ranks, (std::set<int>{0, 1})) << log;
  EXPECT_EQ(json::parse(read_file(out / "summary.json")).at("complete"), true);

  // Each rank reports its own share and the merge (broadcast from rank 0).
  const auto reports = lines_of(read_file(dir.path() / "stdout.txt"));
  ASSERT_EQ(reports.size(), 2u) << log;
  std::set<int> reported;
  for (const std::string& line : reports) {
    const json r = json::parse(line);
    EXPECT_EQ(r.at("scale_out"), "mpi") << line;
    EXPECT_EQ(r.at("ranks"), 2) << line;
    EXPECT_EQ(r.at("assigned"), 5) << line;
    EXPECT_EQ(r.at("completed"), 5) << line;
    EXPECT_EQ(r.at("merged"), 10) << line;
    reported.insert(r.at("rank").get<int>());
  }
  EXPECT_EQ(reported, (std::set<int>{0, 1}));
  EXPECT_TRUE(fs::exists(out / "results.rank-0.jsonl"));
  EXPECT_TRUE(fs::exists(out / "results.rank-1.jsonl"));
}
