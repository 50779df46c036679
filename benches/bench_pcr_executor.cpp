// The PCR executor's 1 kHz loop (hardware/pcr_executor.hpp) against the simulated PCR on the
// virtual bus, next to the arm executor's (hardware/executor.hpp) on simulated CiA 402 drives:
// the host work per cycle — receive, the masters, the tracker, commander + robot controller +
// motor loops (PCR) or monitors + set-points (arm), send, log row — and, when paced, the period
// error and deadline misses.
//   bench_pcr_executor [REFERENCE=circle] [paced|fast] [ARM_JOINTS=2]
// Both work figures leave out the simulated plant's step (the PCR's rod-model equilibrium, the
// arm's CiA 402 drives), printed apart as "sim step"; period error and misses follow CyclePacer's
// definitions (hardware/executor.hpp), the same as bench_executor's.
// `fast` runs on simulated time as fast as possible: overhead figures only.
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "hardware/executor.hpp"
#include "hardware/pcr_executor.hpp"
#include "planners/pcr_sim.hpp"
#include "problems/error.hpp"
#include "problems/robot.hpp"

int main(int argc, char** argv) {
  using namespace trajcal;
  using namespace trajcal::can;
  const std::string reference_name = argc > 1 ? argv[1] : "circle";
  const std::string mode = argc > 2 ? argv[2] : "paced";
  const int joints = argc > 3 ? std::atoi(argv[3]) : 2;
  if ((mode != "paced" && mode != "fast") || joints < 1 || joints > 32) {
    std::fprintf(stderr, "usage: bench_pcr_executor [REFERENCE] [paced|fast] [ARM_JOINTS 1..32]\n");
    return 2;
  }
  const bool paced = mode == "paced";
  try {
    const PcrModel model(load_pcr("pcr"));
    const PcrExecutionReference reference = load_pcr_execution_reference(reference_name, 0.2);
    std::printf("bench_pcr_executor: reference %s (%.1f s), %s, simulated bus\n",
                reference_name.c_str(), reference.reference.duration(),
                paced ? "paced at 1 kHz (SCHED_FIFO tried)" : "simulated time, unpaced");
    std::printf("  %-22s %9s %9s %9s %9s %9s %9s %9s %7s %9s\n", "executor", "work mean",
                "work p99", "sim step", "ctrl upd", "late p50", "late p99", "late max", "misses",
                "RMSE mm");
    double duration = 0.0;
    bool ok = true;
    for (const char* controller : {"cc", "pid", "model"}) {
      PcrExecutorParameters p;
      p.control.controller = parse_pcr_controller(controller);
      p.realtime = paced;
      p.sim.paced = paced;
      const PcrExecutorResult r = PcrExecutor(model, p).run(reference);
      ok = ok && r.reason == PcrStopReason::Finished;
      duration = std::max(duration, r.cycles * 1e-3);
      std::printf(
          "  %-22s %6.1f us %6.1f us %6.1f us %6.1f us %6.1f us %6.1f us %6.1f us %7ld %9.1f  %s\n",
          (std::string("pcr ") + controller).c_str(), r.overhead_mean_us, r.overhead_p99_us,
          r.sim_step_mean_us, r.controller_update_us, r.period_error_p50_us, r.period_error_p99_us,
          r.period_error_max_us, r.deadline_misses, r.tracking_rmse * 1e3,
          pcr_stop_reason_name(r.reason));
    }
    // The arm executor over the same duration: 0.4 rad, 4 s sinusoids from rest.
    ArmExecutorParameters a;
    RawPlan plan;
    for (int j = 0; j < joints; ++j) {
      const std::string name = "j" + std::to_string(j + 1);
      a.limits.joint_names.push_back(name);
      a.limits.lower.push_back(-3.0);
      a.limits.upper.push_back(3.0);
      a.limits.velocity.push_back(2.0);
      a.limits.acceleration.push_back(20.0);
      plan.joint_names.push_back(name);
    }
    const long samples = static_cast<long>(std::llround(duration / 1e-3)) + 1;
    for (long k = 0; k < samples; ++k) {
      const double t = k * 1e-3;
      plan.t.push_back(t);
      std::vector<double> q(joints);
      for (int j = 0; j < joints; ++j)
        q[j] = 0.4 * (1 - std::cos(2 * M_PI * t / 4.0)) * (j % 2 ? -1 : 1);
      plan.q.push_back(std::move(q));
    }
    a.realtime = paced;
    a.sim.paced = paced;
    const ArmExecutorResult r = ArmExecutor(a).run(plan);
    ok = ok && r.reason == StopReason::Finished;
    std::printf("  %-22s %6.1f us %6.1f us %6.1f us %9s %6.1f us %6.1f us %6.1f us %7ld %9s  %s\n",
                ("arm, " + std::to_string(joints) + " joints").c_str(), r.overhead_mean_us,
                r.overhead_p99_us, r.sim_step_mean_us, "-", r.period_error_p50_us,
                r.period_error_p99_us, r.period_error_max_us, r.deadline_misses, "-",
                stop_reason_name(r.reason));
    std::printf(
        "  issue #9 targets: work <= 20 us per cycle; p99 period error <= 100 us, no "
        "missed deadline (idle machine)\n");
    return ok ? 0 : 1;
  } catch (const Error& e) {
    std::fprintf(stderr, "bench_pcr_executor: %s\n", e.what());
    return 2;
  }
}
