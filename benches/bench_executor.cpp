// The executor's 1 kHz loop against simulated CiA 402 drives on the virtual bus (hardware/
// executor.hpp), paced on absolute CLOCK_MONOTONIC deadlines: period error (wake-up lateness
// against the absolute deadline), deadline misses (a cycle starting more than one period late)
// and the executor's work per cycle (receive, monitors, set-points, send, simulated drives
// stepped in the same thread, log row), next to the issue #9 targets.
//   bench_executor [SECONDS=60] [JOINTS=7]
// The simulated drives run inside the measured work (lock-step design), so the overhead figure
// is an upper bound of what the executor alone costs on a real bus.
#include <sched.h>
#include <sys/prctl.h>
#include <time.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "hardware/executor.hpp"

namespace {

double now_s() {
  timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return ts.tv_sec + ts.tv_nsec * 1e-9;
}

// Baseline: a bare 1 kHz clock_nanosleep loop (same scheduling as the executor, no work), so
// the machine's own wake-up latency is printed beside ours.
struct BareLoop {
  double p50 = 0, p99 = 0, max = 0;
  long misses = 0;
};
BareLoop bare_loop(double seconds) {
  sched_param old{};
  const int old_policy = sched_getscheduler(0);
  sched_getparam(0, &old);
  sched_param sp{};
  sp.sched_priority = 80;
  const bool fifo = sched_setscheduler(0, SCHED_FIFO, &sp) == 0;
  prctl(PR_SET_TIMERSLACK, 1UL, 0UL, 0UL, 0UL);
  const long cycles = static_cast<long>(seconds * 1000);
  std::vector<double> late;
  late.reserve(cycles);
  double deadline = now_s() + 0.002;
  BareLoop b;
  for (long k = 0; k < cycles; ++k, deadline += 1e-3) {
    timespec ts;
    ts.tv_sec = static_cast<time_t>(deadline);
    ts.tv_nsec = static_cast<long>((deadline - std::floor(deadline)) * 1e9);
    clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr);
    const double l = now_s() - deadline;
    if (l > 1e-3) ++b.misses;
    late.push_back(std::max(0.0, l) * 1e6);
  }
  if (fifo) sched_setscheduler(0, old_policy, &old);
  std::sort(late.begin(), late.end());
  b.p50 = late[late.size() / 2];
  b.p99 = late[static_cast<std::size_t>(0.99 * (late.size() - 1))];
  b.max = late.back();
  return b;
}

}  // namespace

int main(int argc, char** argv) {
  using namespace trajcal::can;
  const double seconds = argc > 1 ? std::atof(argv[1]) : 60.0;
  const int joints = argc > 2 ? std::atoi(argv[2]) : 7;
  if (!(seconds > 0) || joints < 1 || joints > 32) {
    std::fprintf(stderr, "usage: bench_executor [SECONDS>0] [JOINTS 1..32]\n");
    return 2;
  }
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
  const double bare_seconds = std::min(seconds, 10.0);
  const BareLoop bare = bare_loop(bare_seconds);
  p.realtime = true;
  p.sim.paced = true;
  ArmExecutor executor(p);
  const ArmExecutorResult r = executor.run(plan);
  std::printf(
      "bench_executor: %.0f s plan, %d joints, simulated CiA 402 drives on the virtual bus\n",
      seconds, joints);
  std::printf("  result: %s (%s), %ld cycles\n", stop_reason_name(r.reason), r.message.c_str(),
              r.cycles);
  std::printf("  real time: %s\n",
              r.realtime_note.empty() ? "SCHED_FIFO + mlockall granted" : r.realtime_note.c_str());
  std::printf("  %-34s %12s %12s %s\n", "figure", "ours", "target", "");
  const auto row = [](const char* what, double ours, double target, const char* unit) {
    std::printf("  %-34s %9.1f %-3s %8.1f %-3s %s\n", what, ours, unit, target, unit,
                ours <= target ? "met" : "NOT met");
  };
  row("period error p99", r.period_error_p99_us, 100.0, "us");
  std::printf("  %-34s %9.1f us  (p50 %.1f us)\n", "period error max", r.period_error_max_us,
              r.period_error_p50_us);
  row("deadline misses", static_cast<double>(r.deadline_misses), 0.0, "");
  std::printf(
      "  baseline, bare clock_nanosleep loop (%.0f s, same machine, no work): period error p50 "
      "%.1f us, p99 %.1f us, max %.1f us, %ld deadline misses\n",
      bare_seconds, bare.p50, bare.p99, bare.max, bare.misses);
  row("executor overhead per cycle (mean)", r.overhead_mean_us, 20.0, "us");
  std::printf("  %-34s %9.1f us\n", "executor overhead per cycle (p99)", r.overhead_p99_us);
  return r.reason == StopReason::Finished ? 0 : 1;
}
