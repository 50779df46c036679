// The arm executor's 1 kHz loop against simulated CiA 402 drives on the virtual bus (hardware/
// executor.hpp) next to a bare clock_nanosleep loop, both paced by the same CyclePacer, so both
// report the same figures with the same definitions (executor.hpp): period error = the cycle's
// start (after the sleep / spin, before any work) minus its absolute deadline; deadline miss =
// the cycle ended after the next cycle's deadline; work = the cycle's host work (the executor's
// receive, monitors, set-points, send, log row; the simulated drives' step is timed apart).
//   bench_executor [SECONDS=60] [JOINTS=7] [--reps N] [--config K=V[,K=V...]]... [--log DIR]
// Every repetition runs, per config, the bare loop and the executor for SECONDS each (the order
// alternates between repetitions), configs interleaved: A/B comparisons see the same background
// load. Config keys (RealtimeOptions, applied to both loops): spin=US (busy-wait the last US
// before each deadline), cpu=N (pin to CPU N, -1: no), prio=P (SCHED_FIFO priority), mlock=0|1;
// and work=US: the bare loop busy-waits US per cycle (a stand-in for the executor's work).
// Medians over the repetitions are printed per config, with the executor / bare ratio of p99.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

#include "hardware/executor.hpp"
#include "problems/error.hpp"

namespace {

using namespace trajcal::can;

double now_s() {
  timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return ts.tv_sec + ts.tv_nsec * 1e-9;
}

std::string loadavg() {
  std::ifstream in("/proc/loadavg");
  std::string a, b, c;
  in >> a >> b >> c;
  return a + " " + b + " " + c;
}

struct Config {
  std::string text = "default";
  RealtimeOptions options;
  double bare_work_us = 0.0;  // the bare loop's busy work per cycle
};

Config parse_config(const std::string& text) {
  Config c;
  c.text = text;
  std::size_t from = 0;
  while (from < text.size()) {
    std::size_t comma = text.find(',', from);
    if (comma == std::string::npos) comma = text.size();
    const std::string item = text.substr(from, comma - from);
    const std::size_t eq = item.find('=');
    if (eq == std::string::npos) throw trajcal::Error("config item `" + item + "`: expected K=V");
    const std::string key = item.substr(0, eq);
    const double value = std::atof(item.c_str() + eq + 1);
    if (key == "spin")
      c.options.spin = value * 1e-6;
    else if (key == "cpu")
      c.options.cpu = static_cast<int>(value);
    else if (key == "prio")
      c.options.priority = static_cast<int>(value);
    else if (key == "mlock")
      c.options.lock_memory = value != 0;
    else if (key == "work" && value >= 0 && value < 1000)
      c.bare_work_us = value;
    else
      throw trajcal::Error("config item `" + item + "`: expected spin, cpu, prio, mlock or work");
    from = comma + 1;
  }
  return c;
}

struct Run {
  double p50 = 0, p99 = 0, max = 0, work_mean = 0, work_p99 = 0, spin = 0, sim_step = 0;
  long misses = 0, cycles = 0;
  bool fifo = false, locked = false;
  std::string note;
};

// The bare loop: CyclePacer only, nothing (or `work_us` of busy-waiting) per cycle.
Run bare_loop(double seconds, const RealtimeOptions& options, double work_us) {
  const long cycles = static_cast<long>(std::llround(seconds * 1000));
  Run r;
  {
    CyclePacer pacer(1e-3, true, options, cycles);
    r.fifo = pacer.realtime_scheduling();
    r.locked = pacer.memory_locked();
    r.note = pacer.note();
    pacer.start(now_s() + 2e-3);
    for (long k = 0; k < cycles; ++k) {
      const double start = pacer.wait(true);
      if (work_us > 0)
        while (now_s() - start < work_us * 1e-6) {
        }
      pacer.end_cycle();
    }
    const CycleTiming t = pacer.timing();
    r.p50 = t.period_error_p50_us;
    r.p99 = t.period_error_p99_us;
    r.max = t.period_error_max_us;
    r.misses = t.deadline_misses;
    r.cycles = t.cycles;
    r.work_mean = t.work_mean_us;
    r.work_p99 = t.work_p99_us;
    r.spin = t.spin_mean_us;
  }
  return r;
}

Run executor_run(const ArmExecutorParameters& base, const RealtimeOptions& options,
                 const RawPlan& plan, bool& finished, std::string& message) {
  ArmExecutorParameters p = base;
  p.realtime_options = options;
  const ArmExecutorResult x = ArmExecutor(p).run(plan);
  finished = x.reason == StopReason::Finished;
  message = std::string(stop_reason_name(x.reason)) + " (" + x.message + ")";
  Run r;
  r.p50 = x.period_error_p50_us;
  r.p99 = x.period_error_p99_us;
  r.max = x.period_error_max_us;
  r.misses = x.deadline_misses;
  r.cycles = x.cycles;
  r.work_mean = x.overhead_mean_us;
  r.work_p99 = x.overhead_p99_us;
  r.spin = x.spin_mean_us;
  r.sim_step = x.sim_step_mean_us;
  r.fifo = x.realtime_scheduling;
  r.locked = x.memory_locked;
  r.note = x.realtime_note;
  return r;
}

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const std::size_t m = v.size() / 2;
  return v.size() % 2 ? v[m] : 0.5 * (v[m - 1] + v[m]);
}

void print_run(const char* loop, const Config& c, int rep, const Run& r) {
  std::printf(
      "  rep %d %-8s %-22s p50 %6.1f  p99 %7.1f  max %8.1f us  misses %4ld (%5.1f / 60 s)  "
      "work %5.1f / %5.1f us  sim step %5.1f us  spin %5.1f us  load %s\n",
      rep, loop, c.text.c_str(), r.p50, r.p99, r.max, r.misses,
      r.cycles > 0 ? r.misses * 60000.0 / r.cycles : 0.0, r.work_mean, r.work_p99, r.sim_step,
      r.spin, loadavg().c_str());
  std::fflush(stdout);
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<std::string> positional;
  std::vector<Config> configs;
  int reps = 1;
  std::string log_dir;  // --log DIR: the executor runs' execute.csv (late_us, work_us per cycle)
  try {
    for (int i = 1; i < argc; ++i) {
      const std::string a = argv[i];
      if (a == "--reps" && i + 1 < argc)
        reps = std::atoi(argv[++i]);
      else if (a == "--log" && i + 1 < argc)
        log_dir = argv[++i];
      else if (a == "--config" && i + 1 < argc)
        configs.push_back(parse_config(argv[++i]));
      else if (!a.empty() && a[0] == '-')
        throw trajcal::Error("unknown option " + a);
      else
        positional.push_back(a);
    }
  } catch (const trajcal::Error& e) {
    std::fprintf(stderr, "bench_executor: %s\n", e.what());
    return 2;
  }
  const double seconds = positional.size() > 0 ? std::atof(positional[0].c_str()) : 60.0;
  const int joints = positional.size() > 1 ? std::atoi(positional[1].c_str()) : 7;
  if (!(seconds > 0) || joints < 1 || joints > 32 || reps < 1) {
    std::fprintf(stderr,
                 "usage: bench_executor [SECONDS>0] [JOINTS 1..32] [--reps N] [--config "
                 "spin=US,cpu=N,prio=P,mlock=0|1,work=US]... [--log DIR]\n");
    return 2;
  }
  if (configs.empty()) configs.push_back(Config{});

  ArmExecutorParameters p;
  RawPlan plan;
  for (int j = 0; j < joints; ++j) {
    const std::string name = "j" + std::to_string(j + 1);
    p.limits.joint_names.push_back(name);
    p.limits.lower.push_back(-3.0);
    p.limits.upper.push_back(3.0);
    p.limits.velocity.push_back(2.0);
    p.limits.acceleration.push_back(20.0);
    plan.joint_names.push_back(name);
  }
  const double dt = 1e-3;
  const long samples = static_cast<long>(std::llround(seconds / dt)) + 1;
  for (long k = 0; k < samples; ++k) {
    const double t = k * dt;
    plan.t.push_back(t);
    std::vector<double> q(joints);
    // 0.4 rad, 4 s sinusoids starting at rest (1 - cos), alternating sign per joint.
    for (int j = 0; j < joints; ++j)
      q[j] = 0.4 * (1 - std::cos(2 * M_PI * t / 4.0)) * (j % 2 ? -1 : 1);
    plan.q.push_back(std::move(q));
  }
  p.realtime = true;
  p.sim.paced = true;
  p.log_dir = log_dir;

  std::printf(
      "bench_executor: %.0f s per loop, %d joints, simulated CiA 402 drives on the virtual bus; "
      "%d repetition(s) x %zu config(s); load average %s\n",
      seconds, joints, reps, configs.size(), loadavg().c_str());
  std::vector<std::vector<Run>> bare(configs.size()), exec(configs.size());
  bool ok = true;
  std::string message;
  for (int rep = 0; rep < reps; ++rep) {
    for (std::size_t c = 0; c < configs.size(); ++c) {
      const RealtimeOptions& o = configs[c].options;
      for (int order = 0; order < 2; ++order) {
        if ((order == 0) == (rep % 2 == 0)) {
          bare[c].push_back(bare_loop(seconds, o, configs[c].bare_work_us));
          print_run("bare", configs[c], rep, bare[c].back());
        } else {
          bool finished = false;
          exec[c].push_back(executor_run(p, o, plan, finished, message));
          ok = ok && finished;
          print_run("executor", configs[c], rep, exec[c].back());
        }
      }
    }
  }
  std::printf("  result of the last executor run: %s\n", message.c_str());
  const Run& last = exec.back().back();
  std::printf("  real time: %s\n",
              last.note.empty() ? "SCHED_FIFO + mlockall granted" : last.note.c_str());
  std::printf(
      "  medians over %d repetition(s), %.0f s each; same definitions for both loops "
      "(CyclePacer)\n",
      reps, seconds);
  std::printf("  %-22s %-8s %9s %9s %9s %10s %9s %9s %9s\n", "config", "loop", "p50 us", "p99 us",
              "max us", "misses/60s", "work us", "spin us", "p99 ratio");
  for (std::size_t c = 0; c < configs.size(); ++c) {
    std::vector<double> ratio;
    for (std::size_t k = 0; k < exec[c].size() && k < bare[c].size(); ++k)
      ratio.push_back(exec[c][k].p99 / std::max(1e-3, bare[c][k].p99));
    for (int which = 0; which < 2; ++which) {
      const std::vector<Run>& runs = which == 0 ? bare[c] : exec[c];
      std::vector<double> p50, p99, mx, miss, work, spin;
      for (const Run& r : runs) {
        p50.push_back(r.p50);
        p99.push_back(r.p99);
        mx.push_back(r.max);
        miss.push_back(r.cycles > 0 ? r.misses * 60000.0 / r.cycles : 0.0);
        work.push_back(r.work_mean);
        spin.push_back(r.spin);
      }
      char ratio_text[32] = "";
      if (which == 1) std::snprintf(ratio_text, sizeof ratio_text, "%9.2f", median(ratio));
      std::printf("  %-22s %-8s %9.1f %9.1f %9.1f %10.1f %9.1f %9.1f %s\n", configs[c].text.c_str(),
                  which == 0 ? "bare" : "executor", median(p50), median(p99), median(mx),
                  median(miss), median(work), median(spin), ratio_text);
    }
  }
  // The issue #9 targets, against the executor's medians of the first config.
  std::vector<double> p99, miss, work;
  for (const Run& r : exec[0]) {
    p99.push_back(r.p99);
    miss.push_back(static_cast<double>(r.misses));
    work.push_back(r.work_mean);
  }
  const auto row = [](const char* what, double ours, double target, const char* unit) {
    std::printf("  %-40s %9.1f %-3s %8.1f %-3s %s\n", what, ours, unit, target, unit,
                ours <= target ? "met" : "NOT met");
  };
  std::printf(
      "  issue #9 targets (executor, config %s, median; the idle-machine targets only "
      "count when measured idle):\n",
      configs[0].text.c_str());
  row("period error p99", median(p99), 100.0, "us");
  row("deadline misses per run", median(miss), 0.0, "");
  row("executor overhead per cycle (mean)", median(work), 20.0, "us");
  std::printf("  load average at the end: %s\n", loadavg().c_str());
  return ok ? 0 : 1;
}
