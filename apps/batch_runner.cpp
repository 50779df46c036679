// Batch-job runner: manifest loading, the worker pool, atomic result files, resume, progress,
// rank detection (options / MPI / SLURM array) and the merged outputs. See batch_runner.hpp.
#include "apps/batch_runner.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>
#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <charconv>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <map>
#include <mutex>
#include <optional>
#include <random>
#include <set>
#include <sstream>
#include <system_error>
#include <thread>
#include <unordered_map>

// The C API only; the deprecated C++ bindings are not wanted.
#define OMPI_SKIP_MPICXX 1
#define MPICH_SKIP_MPICXX 1
#include <mpi.h>

#include "problems/error.hpp"
#include "problems/text_files.hpp"

namespace fs = std::filesystem;
using ojson = nlohmann::ordered_json;
using Clock = std::chrono::steady_clock;

namespace trajcal {
namespace {

constexpr size_t kMaxNameLength = 128;

// ---------------------------------------------------------------------------------------
// Names

bool safe_name_char(char c) {
  return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '.' ||
         c == '_' || c == '-';
}

bool is_safe_name(const std::string& name) {
  if (name.empty() || name.size() > kMaxNameLength || name[0] == '.') return false;
  return std::all_of(name.begin(), name.end(), safe_name_char);
}

const char* kSafeNameRule =
    "use letters, digits, '.', '_' and '-', not starting with '.', at most 128 characters";

// A safe name from a file stem: unsafe characters become '_'.
std::string name_from_stem(const std::string& stem) {
  std::string name = stem.substr(0, kMaxNameLength);
  for (char& c : name)
    if (!safe_name_char(c)) c = '_';
  if (name.empty()) return "job";
  if (name[0] == '.') name[0] = '_';
  return name;
}

// ---------------------------------------------------------------------------------------
// YAML -> JSON (for `defaults:`), with YAML 1.2 core-schema typing of plain scalars.

bool matches_int(const std::string& s) {
  size_t i = (!s.empty() && (s[0] == '-' || s[0] == '+')) ? 1 : 0;
  if (i == s.size()) return false;
  for (; i < s.size(); ++i)
    if (s[i] < '0' || s[i] > '9') return false;
  return true;
}

bool matches_float(const std::string& s) {
  size_t i = (!s.empty() && (s[0] == '-' || s[0] == '+')) ? 1 : 0;
  size_t digits = 0;
  while (i < s.size() && s[i] >= '0' && s[i] <= '9') ++i, ++digits;
  if (i < s.size() && s[i] == '.') {
    ++i;
    while (i < s.size() && s[i] >= '0' && s[i] <= '9') ++i, ++digits;
  }
  if (digits == 0) return false;
  if (i < s.size() && (s[i] == 'e' || s[i] == 'E')) {
    ++i;
    if (i < s.size() && (s[i] == '-' || s[i] == '+')) ++i;
    size_t exp_digits = 0;
    while (i < s.size() && s[i] >= '0' && s[i] <= '9') ++i, ++exp_digits;
    if (exp_digits == 0) return false;
  }
  return i == s.size();
}

nlohmann::json scalar_to_json(const YAML::Node& node) {
  const std::string& s = node.Scalar();
  const std::string& tag = node.Tag();
  if (tag == "!" || tag == "tag:yaml.org,2002:str") return s;  // quoted or !!str
  if (s == "~" || s == "null" || s == "Null" || s == "NULL") return nullptr;
  if (s == "true" || s == "True" || s == "TRUE") return true;
  if (s == "false" || s == "False" || s == "FALSE") return false;
  if (matches_int(s)) {
    long long v = 0;
    const char* begin = s.data() + (s[0] == '+' ? 1 : 0);
    const auto r = std::from_chars(begin, s.data() + s.size(), v);
    if (r.ec == std::errc() && r.ptr == s.data() + s.size()) return v;
  }
  if (matches_float(s)) {
    double v = 0;
    const char* begin = s.data() + (s[0] == '+' ? 1 : 0);
    const auto r = std::from_chars(begin, s.data() + s.size(), v);
    if (r.ec == std::errc() && r.ptr == s.data() + s.size()) return v;
  }
  for (const char* inf : {".inf", ".Inf", ".INF", "+.inf", "+.Inf", "+.INF"})
    if (s == inf) return std::numeric_limits<double>::infinity();
  for (const char* inf : {"-.inf", "-.Inf", "-.INF"})
    if (s == inf) return -std::numeric_limits<double>::infinity();
  if (s == ".nan" || s == ".NaN" || s == ".NAN") return std::numeric_limits<double>::quiet_NaN();
  return s;
}

struct ManifestFile {
  std::string path;
  std::string where(const YAML::Node& node) const {
    const YAML::Mark mark = node.Mark();
    return path + ":" + std::to_string(mark.line < 0 ? 1 : mark.line + 1);
  }
};

nlohmann::json yaml_to_json(const ManifestFile& file, const YAML::Node& node) {
  switch (node.Type()) {
    case YAML::NodeType::Scalar: return scalar_to_json(node);
    case YAML::NodeType::Sequence: {
      nlohmann::json array = nlohmann::json::array();
      for (const auto& item : node) array.push_back(yaml_to_json(file, item));
      return array;
    }
    case YAML::NodeType::Map: {
      nlohmann::json object = nlohmann::json::object();
      for (const auto& kv : node) {
        if (!kv.first.IsScalar())
          throw Error(file.where(kv.first) + ": 'defaults' keys must be plain strings");
        object[kv.first.Scalar()] = yaml_to_json(file, kv.second);
      }
      return object;
    }
    default: return nullptr;
  }
}

// ---------------------------------------------------------------------------------------
// Files

std::string errno_text(int err) {
  return std::error_code(err, std::generic_category()).message();
}

void write_all(int fd, const std::string& data, const std::string& what) {
  size_t done = 0;
  while (done < data.size()) {
    const ssize_t n = ::write(fd, data.data() + done, data.size() - done);
    if (n < 0) {
      if (errno == EINTR) continue;
      throw Error("cannot write " + what + ": " + errno_text(errno));
    }
    done += static_cast<size_t>(n);
  }
}

void write_file_atomic(const fs::path& target, const std::string& content) {
  write_file_atomically(target.string(), content);
}

std::optional<std::string> read_text(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return std::nullopt;
  std::ostringstream text;
  text << in.rdbuf();
  if (in.bad()) return std::nullopt;
  return text.str();
}

// A complete result record for `job` (an object with its name and a string status), or nothing.
std::optional<ojson> read_result(const fs::path& path, const BatchJob& job) {
  const auto text = read_text(path);
  if (!text) return std::nullopt;
  ojson record = ojson::parse(*text, nullptr, /*allow_exceptions=*/false);
  if (record.is_discarded() || !record.is_object()) return std::nullopt;
  const auto name = record.find("name"), status = record.find("status");
  if (name == record.end() || !name->is_string() || name->get<std::string>() != job.name)
    return std::nullopt;
  if (status == record.end() || !status->is_string()) return std::nullopt;
  return record;
}

std::string dump_line(const ojson& j) {
  return j.dump(-1, ' ', false, ojson::error_handler_t::replace) + "\n";
}

class AppendFile {
 public:
  explicit AppendFile(const fs::path& path) : path_(path.string()) {
    fd_ = ::open(path.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
    if (fd_ < 0) throw Error("cannot open " + path_ + ": " + errno_text(errno));
  }
  ~AppendFile() { ::close(fd_); }
  AppendFile(const AppendFile&) = delete;
  AppendFile& operator=(const AppendFile&) = delete;
  // One write of the whole line (O_APPEND), serialised between threads.
  void append(const std::string& line) {
    std::lock_guard<std::mutex> lock(mutex_);
    write_all(fd_, line, path_);
  }

 private:
  std::string path_;
  int fd_ = -1;
  std::mutex mutex_;
};

// ---------------------------------------------------------------------------------------
// Merged outputs

std::string csv_field(const std::string& s) {
  const bool quote = s.find_first_of(",\"\r\n") != std::string::npos ||
                     (!s.empty() && (s.front() == ' ' || s.back() == ' ' || s.front() == '\t' ||
                                     s.back() == '\t'));
  if (!quote) return s;
  std::string out = "\"";
  for (char c : s) {
    if (c == '"') out += '"';
    out += c;
  }
  return out + "\"";
}

std::string csv_value(const ojson& v) {
  if (v.is_string()) return csv_field(v.get<std::string>());
  if (v.is_null() || v.is_structured()) return "";
  return csv_field(v.dump());  // numbers (shortest round trip, "." decimal point), booleans
}

struct Paths {
  fs::path out, results, results_jsonl, summary_csv, summary_json;
  explicit Paths(const std::string& out_dir)
      : out(out_dir),
        results(out / "results"),
        results_jsonl(out / "results.jsonl"),
        summary_csv(out / "summary.csv"),
        summary_json(out / "summary.json") {}
  fs::path result_of(const BatchJob& job) const { return results / (job.name + ".json"); }
  fs::path rank_log(int rank) const {
    return out / ("results.rank-" + std::to_string(rank) + ".jsonl");
  }
};

// Rebuilds results.jsonl, summary.csv and summary.json from the per-job files present, and
// returns how many jobs are present. Writers in other processes (SLURM tasks) may add result
// files while this runs: after renaming, the missing jobs are looked for again and the merge
// redone when one has appeared, so the last process to finish leaves a complete merge.
int write_merge(const std::vector<BatchJob>& jobs, const Paths& paths) {
  static const std::set<std::string> kFixed = {"name", "status", "time_s", "message"};
  for (int round = 0;; ++round) {
    std::vector<std::optional<ojson>> records(jobs.size());
    for (size_t i = 0; i < jobs.size(); ++i)
      records[i] = read_result(paths.result_of(jobs[i]), jobs[i]);

    std::string jsonl;
    std::map<std::string, std::string> columns;  // column name -> key in "result"
    std::map<std::string, int> statuses;
    ojson missing = ojson::array();
    int present = 0;
    for (size_t i = 0; i < jobs.size(); ++i) {
      if (!records[i]) {
        missing.push_back(jobs[i].name);
        continue;
      }
      ++present;
      const ojson& r = *records[i];
      jsonl += dump_line(r);
      ++statuses[r.at("status").get<std::string>()];
      const auto result = r.find("result");
      if (result != r.end() && result->is_object())
        for (const auto& kv : result->items())
          if (kv.value().is_primitive())
            columns.emplace(kFixed.count(kv.key()) ? "result." + kv.key() : kv.key(), kv.key());
    }

    std::string csv = "name,status,time_s,message";
    for (const auto& column : columns) csv += "," + csv_field(column.first);
    csv += "\n";
    for (const auto& record : records) {
      if (!record) continue;
      const ojson& r = *record;
      const auto field = [&r](const char* key) {
        const auto it = r.find(key);
        return it == r.end() ? std::string() : csv_value(*it);
      };
      csv += field("name") + "," + field("status") + "," + field("time_s") + "," + field("message");
      const auto result = r.find("result");
      for (const auto& [column, key] : columns) {
        csv += ",";
        if (result == r.end() || !result->is_object()) continue;
        const auto value = result->find(key);
        if (value != result->end()) csv += csv_value(*value);
      }
      csv += "\n";
    }

    ojson summary;
    summary["total"] = jobs.size();
    summary["present"] = present;
    summary["complete"] = present == static_cast<int>(jobs.size());
    summary["statuses"] = statuses;
    summary["missing"] = missing;

    write_file_atomic(paths.results_jsonl, jsonl);
    write_file_atomic(paths.summary_csv, csv);
    write_file_atomic(paths.summary_json,
                      summary.dump(2, ' ', false, ojson::error_handler_t::replace) + "\n");

    bool appeared = false;
    for (size_t i = 0; i < jobs.size() && !appeared; ++i)
      appeared = !records[i] && read_result(paths.result_of(jobs[i]), jobs[i]).has_value();
    if (!appeared || round >= 100) return present;
  }
}

// ---------------------------------------------------------------------------------------
// Progress

std::string format_duration(double s) {
  char buffer[64];
  if (!(s >= 0) || !std::isfinite(s)) return "?";
  if (s < 60) {
    std::snprintf(buffer, sizeof buffer, "%.1f s", s);
  } else if (s < 3600) {
    const long t = std::lround(s);
    std::snprintf(buffer, sizeof buffer, "%ldm%02lds", t / 60, t % 60);
  } else {
    const long t = std::lround(s / 60);
    std::snprintf(buffer, sizeof buffer, "%ldh%02ldm", t / 60, t % 60);
  }
  return buffer;
}

std::string format_eta(double s) {
  if (!(s >= 0) || !std::isfinite(s)) return "?";
  if (s < 60) return std::to_string(std::lround(std::ceil(s))) + " s";
  return format_duration(s);
}

bool stream_is_terminal(const std::ostream* os) {
  int fd = -1;
  if (os == &std::cerr || os == &std::clog) fd = 2;
  if (os == &std::cout) fd = 1;
  return fd >= 0 && ::isatty(fd) == 1;
}

class ProgressReporter {
 public:
  using Mode = BatchOptions::Progress;
  ProgressReporter(Mode mode, std::ostream* os, int assigned, const std::string& prefix)
      : os_(os ? os : &std::cerr), assigned_(assigned), prefix_(prefix), start_(Clock::now()) {
    mode_ = mode == Mode::Auto ? (stream_is_terminal(os_) ? Mode::Bar : Mode::Lines) : mode;
  }

  void start(int skipped, int skipped_failed, int threads, const std::string& where) {
    std::lock_guard<std::mutex> lock(mutex_);
    done_ = skipped;
    failed_ = skipped_failed;
    if (mode_ == Mode::Lines) {
      std::ostringstream line;
      line << prefix_ << assigned_ << " jobs";
      if (skipped > 0) line << " (" << skipped << " already done)";
      line << ", " << threads << (threads == 1 ? " thread" : " threads") << ", results in " << where
           << "\n";
      *os_ << line.str() << std::flush;
      last_line_ = Clock::now();
    } else if (mode_ == Mode::Bar) {
      draw_bar(false);
    }
  }

  void job_done(bool ok) {
    std::lock_guard<std::mutex> lock(mutex_);
    ++done_;
    ++completed_;
    if (!ok) ++failed_;
    changed_ = true;
    update();
  }

  void tick() {
    std::lock_guard<std::mutex> lock(mutex_);
    update();
  }

  void finish() {
    std::lock_guard<std::mutex> lock(mutex_);
    if (finished_) return;
    finished_ = true;
    if (mode_ == Mode::Bar) {
      draw_bar(true);
    } else if (mode_ == Mode::Lines) {
      std::ostringstream line;
      line << prefix_ << done_ << "/" << assigned_ << " done (" << failed_ << " failed) in "
           << format_duration(elapsed()) << "\n";
      *os_ << line.str() << std::flush;
    }
  }

  void note(const std::string& text) {
    std::lock_guard<std::mutex> lock(mutex_);
    if (mode_ == Mode::None) return;
    *os_ << prefix_ << text << "\n" << std::flush;
  }

 private:
  double elapsed() const { return std::chrono::duration<double>(Clock::now() - start_).count(); }

  double eta() const {
    if (completed_ == 0) return -1;
    return elapsed() / completed_ * (assigned_ - done_);
  }

  // Called with mutex_ held.
  void update() {
    if (finished_) return;
    const auto now = Clock::now();
    if (mode_ == Mode::Bar) {
      if (now - last_draw_ >= std::chrono::milliseconds(100)) draw_bar(false);
    } else if (mode_ == Mode::Lines) {
      const auto since = now - last_line_;
      if ((changed_ && since >= std::chrono::seconds(1)) || since >= std::chrono::seconds(60)) {
        std::ostringstream line;
        line << prefix_ << done_ << "/" << assigned_ << " done (" << failed_ << " failed), "
             << format_duration(elapsed()) << ", ETA " << format_eta(eta()) << "\n";
        *os_ << line.str() << std::flush;
        last_line_ = now;
        changed_ = false;
      }
    }
  }

  void draw_bar(bool final) {
    constexpr int kWidth = 30;
    const int filled = assigned_ > 0
                           ? static_cast<int>(static_cast<long long>(kWidth) * done_ / assigned_)
                           : kWidth;
    std::string bar(kWidth, ' ');
    for (int i = 0; i < filled; ++i) bar[i] = '=';
    if (filled < kWidth && done_ > 0) bar[filled] = '>';
    std::ostringstream line;
    line << "\r" << prefix_ << "[" << bar << "] " << done_ << "/" << assigned_ << " jobs, "
         << failed_ << " failed, " << format_duration(elapsed());
    if (!final) line << ", ETA " << format_eta(eta());
    std::string text = line.str();
    const size_t length = text.size();
    if (length < last_bar_length_) text.append(last_bar_length_ - length, ' ');
    last_bar_length_ = length;
    if (final) text += "\n";
    *os_ << text << std::flush;
    last_draw_ = Clock::now();
  }

  Mode mode_;
  std::ostream* os_;
  int assigned_;
  std::string prefix_;
  Clock::time_point start_, last_line_{}, last_draw_{};
  std::mutex mutex_;
  int done_ = 0, completed_ = 0, failed_ = 0;
  bool changed_ = false, finished_ = false;
  size_t last_bar_length_ = 0;
};

// ---------------------------------------------------------------------------------------
// Ranks

bool launched_by_mpi() {
  for (const char* var : {"OMPI_COMM_WORLD_SIZE", "PMIX_RANK", "PMI_SIZE"})
    if (std::getenv(var)) return true;
  return false;
}

// Initialises MPI unless the program already did, and finalises what it initialised.
class MpiSession {
 public:
  MpiSession() {
    int initialized = 0, finalized = 0;
    MPI_Initialized(&initialized);
    MPI_Finalized(&finalized);
    if (finalized)
      throw Error(
          "MPI was already finalised in this process (run_batch initialises and "
          "finalises MPI itself; call it once per process, or initialise MPI in the program)");
    if (!initialized) {
      int provided = 0;
      // Only the main thread calls MPI; the workers never do.
      MPI_Init_thread(nullptr, nullptr, MPI_THREAD_FUNNELED, &provided);
      owner_ = true;
    }
    MPI_Comm_rank(MPI_COMM_WORLD, &rank_);
    MPI_Comm_size(MPI_COMM_WORLD, &size_);
  }
  ~MpiSession() {
    if (owner_) MPI_Finalize();
  }
  MpiSession(const MpiSession&) = delete;
  MpiSession& operator=(const MpiSession&) = delete;
  int rank() const { return rank_; }
  int size() const { return size_; }

 private:
  bool owner_ = false;
  int rank_ = 0, size_ = 1;
};

std::optional<long long> env_integer(const char* name) {
  const char* text = std::getenv(name);
  if (!text) return std::nullopt;
  const std::string s(text);
  long long v = 0;
  const auto r = std::from_chars(s.data(), s.data() + s.size(), v);
  if (s.empty() || r.ec != std::errc() || r.ptr != s.data() + s.size())
    throw Error(std::string(name) + "='" + s + "' is not an integer");
  return v;
}

// This SLURM array task's 0-based index and the number of tasks, when in a job array.
std::optional<std::pair<int, int>> slurm_array_share() {
  const auto id = env_integer("SLURM_ARRAY_TASK_ID");
  if (!id) return std::nullopt;
  const long long min = env_integer("SLURM_ARRAY_TASK_MIN").value_or(0);
  const long long step = env_integer("SLURM_ARRAY_TASK_STEP").value_or(1);
  if (step < 1) throw Error("SLURM_ARRAY_TASK_STEP must be at least 1");
  std::optional<long long> count = env_integer("SLURM_ARRAY_TASK_COUNT");
  if (!count) {
    const auto max = env_integer("SLURM_ARRAY_TASK_MAX");
    if (!max)
      throw Error(
          "SLURM_ARRAY_TASK_ID is set but neither SLURM_ARRAY_TASK_COUNT nor "
          "SLURM_ARRAY_TASK_MAX is");
    count = (*max - min) / step + 1;
  }
  const long long offset = *id - min;
  if (*count < 1 || offset < 0 || offset % step != 0 || offset / step >= *count)
    throw Error("SLURM array task " + std::to_string(*id) + " (min " + std::to_string(min) +
                ", step " + std::to_string(step) + ", count " + std::to_string(*count) +
                ") is not one of count evenly spaced tasks; use a range such as --array=0-" +
                std::to_string(std::max(0LL, *count - 1)));
  return std::make_pair(static_cast<int>(offset / step), static_cast<int>(*count));
}

void validate_jobs(const std::vector<BatchJob>& jobs) {
  std::unordered_map<std::string, size_t> seen;
  for (size_t i = 0; i < jobs.size(); ++i) {
    const std::string& name = jobs[i].name;
    if (!is_safe_name(name))
      throw Error("job " + std::to_string(i + 1) + ": name '" + name +
                  "' is not file-system safe (" + kSafeNameRule + ")");
    const auto [it, inserted] = seen.emplace(name, i);
    if (!inserted)
      throw Error("job " + std::to_string(i + 1) + ": duplicate job name '" + name +
                  "' (also job " + std::to_string(it->second + 1) + ")");
  }
}

bool is_success(const BatchOptions& options, const std::string& status) {
  return std::find(options.success_statuses.begin(), options.success_statuses.end(), status) !=
         options.success_statuses.end();
}

}  // namespace

// ---------------------------------------------------------------------------------------
// Manifest

BatchManifest load_batch_manifest(const std::string& path) {
  const ManifestFile file{path};
  std::error_code ec;
  if (fs::is_directory(path, ec)) throw Error(path + ": is a directory, not a batch manifest");
  const auto text = read_text(path);
  if (!text) throw Error(path + ": cannot open batch manifest");

  YAML::Node root;
  try {
    root = YAML::Load(*text);
  } catch (const YAML::Exception& e) {
    throw Error(path + ":" + std::to_string(e.mark.line + 1) + ": invalid YAML: " + e.msg);
  }
  if (!root.IsDefined() || root.IsNull())
    throw Error(path + ":1: empty batch manifest (expected a 'jobs:' list)");
  if (!root.IsMap())
    throw Error(file.where(root) + ": a batch manifest is a mapping with a 'jobs:' list");

  BatchManifest manifest;
  manifest.path = path;
  manifest.defaults = nlohmann::json::object();
  std::optional<YAML::Node> jobs_opt;
  for (const auto& kv : root) {
    const std::string key = kv.first.IsScalar() ? kv.first.Scalar() : "";
    if (key == "jobs") {
      jobs_opt.emplace(kv.second);
    } else if (key == "defaults") {
      if (kv.second.IsNull()) continue;
      if (!kv.second.IsMap()) throw Error(file.where(kv.second) + ": 'defaults' must be a mapping");
      manifest.defaults = yaml_to_json(file, kv.second);
    } else {
      throw Error(file.where(kv.first) + ": unknown key '" + key +
                  "' (a batch manifest has 'jobs' and 'defaults')");
    }
  }
  if (!jobs_opt) throw Error(file.where(root) + ": missing 'jobs:' list");
  const YAML::Node& jobs_node = *jobs_opt;
  if (jobs_node.IsNull()) throw Error(file.where(jobs_node) + ": 'jobs' is empty");
  if (!jobs_node.IsSequence())
    throw Error(file.where(jobs_node) + ": 'jobs' must be a list of job files");
  if (jobs_node.size() == 0) throw Error(file.where(jobs_node) + ": 'jobs' is empty");

  const fs::path base = fs::path(path).parent_path();
  struct Seen {
    size_t index;
    std::string where;
  };
  std::unordered_map<std::string, Seen> names;
  size_t index = 0;
  for (const auto& entry : jobs_node) {
    ++index;
    const std::string label = "job " + std::to_string(index);
    std::optional<YAML::Node> file_opt, name_opt;
    if (entry.IsScalar()) {
      file_opt.emplace(entry);
    } else if (entry.IsMap()) {
      for (const auto& kv : entry) {
        const std::string key = kv.first.IsScalar() ? kv.first.Scalar() : "";
        if (key == "file") {
          file_opt.emplace(kv.second);
        } else if (key == "name") {
          name_opt.emplace(kv.second);
        } else {
          throw Error(file.where(kv.first) + ": " + label + ": unknown key '" + key +
                      "' (a job has 'file' and 'name')");
        }
      }
      if (!file_opt) throw Error(file.where(entry) + ": " + label + ": missing 'file'");
    } else {
      throw Error(file.where(entry) + ": " + label +
                  ": expected a file path or a mapping {file: PATH, name: NAME}");
    }
    const YAML::Node& file_node = *file_opt;
    if (!file_node.IsScalar() || file_node.Scalar().empty())
      throw Error(file.where(file_node) + ": " + label + ": 'file' must be a non-empty path");
    const std::string given = file_node.Scalar();
    const std::string entry_label = label + " ('" + given + "')";

    fs::path resolved = fs::path(given);
    if (resolved.is_relative()) resolved = base / resolved;
    resolved = resolved.lexically_normal();
    std::error_code status_ec;
    const fs::file_status status = fs::status(resolved, status_ec);
    if (!fs::exists(status))
      throw Error(file.where(file_node) + ": " + entry_label +
                  ": file not found: " + resolved.string());
    if (fs::is_directory(status))
      throw Error(file.where(file_node) + ": " + entry_label +
                  ": is a directory, not a job file: " + resolved.string());

    BatchJob job;
    job.file = resolved.string();
    std::string where = file.where(entry);
    if (name_opt) {
      const YAML::Node& name_node = *name_opt;
      if (!name_node.IsScalar() || !is_safe_name(name_node.Scalar()))
        throw Error(file.where(name_node) + ": " + entry_label + ": name '" +
                    (name_node.IsScalar() ? name_node.Scalar() : std::string("?")) +
                    "' is not file-system safe (" + kSafeNameRule + ")");
      job.name = name_node.Scalar();
      where = file.where(name_node);
    } else {
      job.name = name_from_stem(resolved.stem().string());
    }
    const auto [it, inserted] = names.emplace(job.name, Seen{index, where});
    if (!inserted)
      throw Error(where + ": " + entry_label + ": duplicate job name '" + job.name + "' (job " +
                  std::to_string(it->second.index) + " at " + it->second.where +
                  " has it too; give one of them a 'name:')");
    manifest.jobs.push_back(std::move(job));
  }
  return manifest;
}

// ---------------------------------------------------------------------------------------
// run_batch

BatchSummary run_batch(const std::vector<BatchJob>& jobs, const JobFunction& job_function,
                       const BatchOptions& options) {
  const auto start = Clock::now();
  if (!job_function) throw Error("run_batch: no job function");
  if (options.out_dir.empty()) throw Error("no output directory given");
  if (options.threads < 0)
    throw Error("threads must be at least 1 (or 0 for one per CPU), got " +
                std::to_string(options.threads));
  validate_jobs(jobs);

  BatchSummary summary;
  summary.total = static_cast<int>(jobs.size());
  std::optional<MpiSession> mpi;
  if (options.rank != -1 || options.ranks != -1) {
    if (options.ranks < 1 || options.rank < 0 || options.rank >= options.ranks)
      throw Error("rank " + std::to_string(options.rank) + " of " + std::to_string(options.ranks) +
                  " is not valid (need 0 <= rank < ranks)");
    summary.rank = options.rank;
    summary.ranks = options.ranks;
    summary.scale_out = "options";
  } else {
    // Validate SLURM variables before MPI is initialised, so every rank fails alike.
    const auto slurm = slurm_array_share();
    if (launched_by_mpi()) {
      mpi.emplace();
      summary.rank = mpi->rank();
      summary.ranks = mpi->size();
      summary.scale_out = "mpi";
      if (slurm) {  // mpirun inside each task of a job array: split both ways
        summary.rank += slurm->first * mpi->size();
        summary.ranks *= slurm->second;
        summary.scale_out = "mpi+slurm";
      }
    } else if (slurm) {
      summary.rank = slurm->first;
      summary.ranks = slurm->second;
      summary.scale_out = "slurm";
    } else {
      summary.scale_out = "single";
    }
  }

  const Paths paths(options.out_dir);
  summary.results_jsonl = paths.results_jsonl.string();
  summary.summary_csv = paths.summary_csv.string();
  summary.summary_json = paths.summary_json.string();

  const std::string prefix = summary.ranks > 1 ? "batch[rank " + std::to_string(summary.rank) +
                                                     " of " + std::to_string(summary.ranks) + "]: "
                                               : "batch: ";
  std::vector<size_t> mine;
  for (size_t i = 0; i < jobs.size(); ++i)
    if (static_cast<int>(i % static_cast<size_t>(summary.ranks)) == summary.rank) mine.push_back(i);
  summary.assigned = static_cast<int>(mine.size());
  ProgressReporter progress(options.progress, options.progress_stream, summary.assigned, prefix);

  // This rank's share. Errors are kept, not thrown, until every MPI rank has reached the
  // collective calls below (a rank that throws early must not leave the others waiting).
  std::exception_ptr error;
  try {
    std::error_code ec;
    fs::create_directories(paths.results, ec);
    if (ec && !fs::is_directory(paths.results))
      throw Error("cannot create output directory '" + options.out_dir + "': " + ec.message());

    std::vector<size_t> pending;
    int skipped_failed = 0;
    for (size_t i : mine) {
      const auto record =
          options.resume ? read_result(paths.result_of(jobs[i]), jobs[i]) : std::optional<ojson>();
      if (!record) {
        pending.push_back(i);
        continue;
      }
      ++summary.skipped;
      if (is_success(options, (*record)["status"].get<std::string>())) {
        ++summary.succeeded;
      } else {
        ++summary.failed;
        ++skipped_failed;
      }
    }

    int threads = options.threads == 0 ? static_cast<int>(std::thread::hardware_concurrency())
                                       : options.threads;
    threads = std::max(1, std::min<int>(threads, static_cast<int>(pending.size())));
    progress.start(summary.skipped, skipped_failed, threads, paths.results.string());

    AppendFile log(paths.rank_log(summary.rank));
    std::atomic<size_t> next{0};
    std::atomic<bool> stop{false};
    std::atomic<int> succeeded{0}, failed{0}, completed{0};
    std::mutex mutex;  // guards first_error and running
    std::condition_variable wake;
    std::exception_ptr first_error;
    int running = 0;

    const auto worker = [&](int worker_index) {
      for (;;) {
        if (stop.load()) break;
        const size_t k = next.fetch_add(1);
        if (k >= pending.size()) break;
        const BatchJob& job = jobs[pending[k]];
        const auto job_start = Clock::now();
        JobOutcome outcome;
        try {
          outcome = job_function(job, worker_index);
        } catch (const std::exception& e) {
          outcome = JobOutcome{"error", e.what(), nullptr};
        } catch (...) {
          outcome = JobOutcome{"error", "unknown exception (not a std::exception)", nullptr};
        }
        const double time_s = std::chrono::duration<double>(Clock::now() - job_start).count();
        if (outcome.status.empty()) {
          outcome.message = "job function returned no status" +
                            (outcome.message.empty() ? "" : ": " + outcome.message);
          outcome.status = "error";
        }
        ojson record;
        record["name"] = job.name;
        record["file"] = job.file;
        record["status"] = outcome.status;
        record["message"] = outcome.message;
        record["time_s"] = time_s;
        record["rank"] = summary.rank;
        if (outcome.result.is_null()) {
          record["result"] = ojson::object();
        } else if (outcome.result.is_object()) {
          record["result"] = ojson(outcome.result);
        } else {
          record["result"] = ojson{{"value", ojson(outcome.result)}};
        }
        try {
          write_file_atomic(paths.result_of(job),
                            record.dump(2, ' ', false, ojson::error_handler_t::replace) + "\n");
          log.append(dump_line(record));
        } catch (...) {
          std::lock_guard<std::mutex> lock(mutex);
          if (!first_error) first_error = std::current_exception();
          stop = true;
          break;
        }
        const bool ok = is_success(options, outcome.status);
        ++completed;
        ++(ok ? succeeded : failed);
        progress.job_done(ok);
        wake.notify_one();
      }
      std::lock_guard<std::mutex> lock(mutex);
      --running;
      wake.notify_one();
    };

    std::vector<std::thread> pool;
    if (!pending.empty()) {
      try {
        for (int w = 0; w < threads; ++w) {
          {
            std::lock_guard<std::mutex> lock(mutex);
            ++running;
          }
          try {
            pool.emplace_back(worker, w);
          } catch (...) {
            std::lock_guard<std::mutex> lock(mutex);
            --running;
            throw;
          }
        }
      } catch (...) {
        stop = true;
        for (auto& t : pool) t.join();
        throw;
      }
      std::unique_lock<std::mutex> lock(mutex);
      while (running > 0) {
        wake.wait_for(lock, std::chrono::milliseconds(250));
        lock.unlock();
        progress.tick();
        lock.lock();
      }
      lock.unlock();
      for (auto& t : pool) t.join();
    }
    summary.completed = completed;
    summary.succeeded += succeeded;
    summary.failed += failed;
    progress.finish();
    if (first_error) std::rethrow_exception(first_error);
  } catch (...) {
    error = std::current_exception();
  }

  if (mpi) {
    int ok = error ? 0 : 1, all_ok = 0;
    MPI_Allreduce(&ok, &all_ok, 1, MPI_INT, MPI_MIN, MPI_COMM_WORLD);  // also the barrier
    int merged = -1;
    if (mpi->rank() == 0 && !error) {
      try {
        merged = write_merge(jobs, paths);
      } catch (...) {
        error = std::current_exception();
      }
    }
    MPI_Bcast(&merged, 1, MPI_INT, 0, MPI_COMM_WORLD);
    summary.merged = merged;
    if (!all_ok && !error) progress.note("another rank failed; the merge may be incomplete");
  } else if (!error) {
    try {
      summary.merged = write_merge(jobs, paths);
    } catch (...) {
      error = std::current_exception();
    }
  }
  const bool mpi_merge_elsewhere = mpi && mpi->rank() != 0;
  mpi.reset();  // MPI_Finalize when run_batch initialised MPI
  if (error) std::rethrow_exception(error);

  if (summary.merged >= 0 && !mpi_merge_elsewhere)
    progress.note("merged " + std::to_string(summary.merged) + " of " +
                  std::to_string(summary.total) + " jobs into " + summary.results_jsonl + " and " +
                  summary.summary_csv);
  summary.wall_s = std::chrono::duration<double>(Clock::now() - start).count();
  return summary;
}

}  // namespace trajcal
