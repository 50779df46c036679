// ArmExecutor against simulated CiA 402 drives on the virtual bus: plan validation before any
// enabling frame, the 1 kHz loop to Finished, every fault path ending in a stop with a complete
// log that says why. No wall-clock assertion (jitter figures are only printed).
#include <gtest/gtest.h>
#include <time.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <sstream>
#include <thread>
#include <utility>
#include <vector>

#include "hardware/cia402.hpp"
#include "hardware/executor.hpp"
#include "hardware/simulated_drives.hpp"
#include "hardware/virtual_bus.hpp"
#include "problems/error.hpp"
#include "problems/robot.hpp"
#include "solvers/momentum_observer.hpp"
#include "tests/support/allocation_counter.hpp"
#include "tests/support/executor_log.hpp"

namespace trajcal::can {
namespace {

namespace fs = std::filesystem;

RawPlan smooth_plan(int joints, double duration, double amplitude, double dt = 1e-3) {
  RawPlan plan;
  for (int j = 0; j < joints; ++j) plan.joint_names.push_back("j" + std::to_string(j + 1));
  const int samples = static_cast<int>(std::round(duration / dt)) + 1;
  for (int k = 0; k < samples; ++k) {
    const double t = k * dt;
    plan.t.push_back(t);
    std::vector<double> q;
    for (int j = 0; j < joints; ++j)
      q.push_back(0.1 * j + amplitude * 0.5 * (1 - std::cos(M_PI * t / duration)));
    plan.q.push_back(q);
  }
  return plan;
}

ArmExecutorParameters parameters(int joints, const std::string& log_name) {
  ArmExecutorParameters p;
  for (int j = 0; j < joints; ++j) {
    p.limits.joint_names.push_back("j" + std::to_string(j + 1));
    p.limits.lower.push_back(-3.0);
    p.limits.upper.push_back(3.0);
    p.limits.velocity.push_back(2.0);
    p.limits.acceleration.push_back(20.0);
  }
  p.realtime = false;
  p.sim.paced = false;  // simulated time only: fast and deterministic
  p.log_dir = (fs::temp_directory_path() / ("trajcal_exec_" + log_name)).string();
  fs::remove_all(p.log_dir);
  return p;
}

using Log = test::ExecutorLog;
Log read_log(const std::string& path) {
  return test::read_executor_log(path);
}

void expect_complete_log(const ArmExecutorResult& r) {
  ASSERT_FALSE(r.log_csv.empty());
  ASSERT_TRUE(fs::exists(r.log_csv));
  const Log log = read_log(r.log_csv);
  EXPECT_EQ(log.stop_reason, stop_reason_name(r.reason));
  EXPECT_EQ(log.declared_cycles, r.cycles);
  EXPECT_EQ(log.rows, r.cycles);  // one row per executed cycle
  EXPECT_TRUE(log.has_end);
}

void print(const ArmExecutorResult& r) {
  std::printf(
      "  [%s] %s; final %s; cycles %ld; period error p50/p99/max %.1f/%.1f/%.1f us; overhead "
      "mean %.1f us; max ferr %.4f rad\n",
      stop_reason_name(r.reason), r.message.c_str(), r.final_state.c_str(), r.cycles,
      r.period_error_p50_us, r.period_error_p99_us, r.period_error_max_us, r.overhead_mean_us,
      r.max_following_error);
}

TEST(ExecutorValidation, LoadsTrajectoryCsvByName) {
  const fs::path path = fs::temp_directory_path() / "trajcal_exec_plan.csv";
  {
    std::ofstream out(path);
    out << "t,other,j2,j1\n0,9,0.2,0.1\n0.001,9,0.2,0.1\n";
  }
  const RawPlan plan = load_plan_csv(path.string(), {"j1", "j2"});
  ASSERT_EQ(plan.q.size(), 2u);
  EXPECT_DOUBLE_EQ(plan.q[0][0], 0.1);
  EXPECT_DOUBLE_EQ(plan.q[0][1], 0.2);
}

TEST(ExecutorValidation, RejectsNanLimitsCountAndJumps) {
  const ArmExecutorParameters p = parameters(2, "validation");
  RawPlan nan = smooth_plan(2, 0.5, 0.3);
  nan.q[100][1] = std::numeric_limits<double>::quiet_NaN();
  try {
    validate_arm_plan(nan, p.limits, 1e-3);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("sample 100"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("j2"), std::string::npos) << e.what();
  }
  RawPlan position = smooth_plan(2, 10.0, 3.5);  // slow, but beyond 3 rad
  try {
    validate_arm_plan(position, p.limits, 1e-3);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("outside the limits"), std::string::npos) << e.what();
  }
  RawPlan velocity = smooth_plan(2, 0.5, 0.3);
  for (std::size_t k = 0; k < velocity.q.size(); ++k) velocity.q[k][0] = 2.5 * velocity.t[k];
  try {
    validate_arm_plan(velocity, p.limits, 1e-3);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("velocity"), std::string::npos) << e.what();
  }
  RawPlan count = smooth_plan(3, 0.5, 0.3);
  EXPECT_THROW(validate_arm_plan(count, p.limits, 1e-3), Error);
  RawPlan jump = smooth_plan(2, 0.5, 0.3);
  for (std::size_t k = 200; k < jump.q.size(); ++k) jump.q[k][0] += 0.05;
  try {
    validate_arm_plan(jump, p.limits, 1e-3);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("sample 200"), std::string::npos) << e.what();
  }
  RawPlan backwards = smooth_plan(2, 0.5, 0.3);
  backwards.t[10] = backwards.t[9];
  EXPECT_THROW(validate_arm_plan(backwards, p.limits, 1e-3), Error);
}

TEST(ExecutorValidation, ResamplesCoarsePlans) {
  const ArmExecutorParameters p = parameters(2, "resample");
  const RawPlan coarse = smooth_plan(2, 1.0, 0.3, 0.01);
  const ArmPlan plan = validate_arm_plan(coarse, p.limits, 1e-3);
  ASSERT_EQ(plan.samples(), 1001);
  EXPECT_NEAR(plan.q[505][0], 0.3 * 0.5 * (1 - std::cos(M_PI * 0.505)), 1e-5);
}

// Records every frame on the bus, to prove nothing enabling a drive was sent.
struct BusSpy {
  explicit BusSpy(std::shared_ptr<VirtualBus> bus) : endpoint(bus->open_endpoint("spy")) {}
  bool saw_enable() {
    Frame f;
    bool enable = false;
    while (endpoint->receive(f, 0.0) == TransportStatus::Ok) {
      ++frames;
      if (f.id == canopen::kNmtId && f.size == 2 && f.data[0] == 0x01) enable = true;
      if (f.id > canopen::kRpdo1Base && f.id < canopen::kRpdo1Base + 128 && f.size == 6 &&
          (f.data[0] & 0x0F) == 0x0F)
        enable = true;
    }
    return enable;
  }
  std::unique_ptr<Transport> endpoint;
  long frames = 0;
};

// CyclePacer's definitions (the arm and PCR executors and bench_executor's bare loop share
// them). No wall-clock figure is asserted, only orderings the clock guarantees: a cycle never
// starts before its deadline (clock_nanosleep TIMER_ABSTIME never returns early, the spin waits
// the rest), and a cycle that itself lasts longer than the period ends after the next deadline.
TEST(CyclePacer, DefinitionsOfPeriodErrorAndDeadlineMiss) {
  const auto now = [] {
    timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
  };
  for (const double spin : {0.0, 2e-4}) {
    RealtimeOptions o;
    o.spin = spin;
    CyclePacer pacer(1e-3, false, o, 16);  // no SCHED_FIFO: any machine
    EXPECT_FALSE(pacer.realtime_scheduling());
    const double first = now() + 2e-3;
    pacer.start(first);
    for (int k = 0; k < 10; ++k) {
      const double start = pacer.wait(true);
      EXPECT_GE(start, first + k * 1e-3 - 1e-9) << "cycle " << k << " started early";
      EXPECT_GE(pacer.lateness(), 0.0);
      if (k == 5) {  // one cycle lasting 1.5 periods: it ends after the next deadline
        while (now() - start < 1.5e-3) {
        }
      }
      pacer.end_cycle();
    }
    const CycleTiming t = pacer.timing();
    EXPECT_EQ(t.cycles, 10);
    EXPECT_GE(t.deadline_misses, 1);
    EXPECT_GE(t.period_error_max_us, t.period_error_p99_us);
    EXPECT_GE(t.period_error_p99_us, t.period_error_p50_us);
    EXPECT_GE(t.work_max_us, 1500.0);  // the long cycle's work
  }
  // Unpaced (simulated time): no sleep, no period error, no misses, work still measured.
  CyclePacer unpaced(1e-3, false, RealtimeOptions{}, 4);
  unpaced.start(now() + 10.0);
  for (int k = 0; k < 6; ++k) {  // beyond the capacity: not recorded, no allocation
    unpaced.wait(false);
    EXPECT_EQ(unpaced.lateness(), 0.0);
    unpaced.end_cycle();
  }
  EXPECT_EQ(unpaced.timing().cycles, 4);
  EXPECT_EQ(unpaced.timing().deadline_misses, 0);
  EXPECT_EQ(unpaced.timing().period_error_max_us, 0.0);
  // Bad options are refused, naming the field.
  RealtimeOptions bad;
  bad.spin = 1e-3;
  EXPECT_THROW(CyclePacer(1e-3, false, bad, 1), Error);
  bad = RealtimeOptions{};
  bad.priority = 0;
  EXPECT_THROW(CyclePacer(1e-3, false, bad, 1), Error);
}

TEST(Executor, RejectedPlanSendsNothing) {
  for (int variant = 0; variant < 3; ++variant) {
    ArmExecutorParameters p = parameters(2, "rejected" + std::to_string(variant));
    p.sim.bus = std::make_shared<VirtualBus>("spy-bus");
    BusSpy spy(p.sim.bus);
    RawPlan plan = smooth_plan(variant == 2 ? 3 : 2, 0.5, variant == 1 ? 3.5 : 0.3);
    if (variant == 0) plan.q[10][0] = std::numeric_limits<double>::quiet_NaN();
    ArmExecutor executor(p);
    const ArmExecutorResult r = executor.run(plan);
    print(r);
    EXPECT_EQ(r.reason, StopReason::PlanRejected);
    EXPECT_EQ(r.cycles, 0);
    EXPECT_FALSE(spy.saw_enable());
    EXPECT_EQ(spy.frames, 0);
    expect_complete_log(r);
  }
}

TEST(Executor, ShortPlanFinishesWithBoundedFollowingError) {
  ArmExecutorParameters p = parameters(3, "finish");
  p.sim.paced = true;  // the real 1 kHz loop on absolute deadlines
  p.candump = true;
  const RawPlan plan = smooth_plan(3, 1.0, 0.4);
  ArmExecutor executor(p);
  const ArmExecutorResult r = executor.run(plan);
  print(r);
  EXPECT_EQ(r.reason, StopReason::Finished) << r.message;
  EXPECT_EQ(r.plan_samples_streamed, static_cast<long>(plan.q.size()));
  EXPECT_LT(r.max_following_error, 0.01);
  EXPECT_EQ(r.approach_duration, 0.0);
  EXPECT_EQ(r.final_state, "stopped");
  expect_complete_log(r);
  ASSERT_TRUE(fs::exists(r.candump_log));
  EXPECT_GT(fs::file_size(r.candump_log), 1000u);
}

ArmExecutorParameters medarm_parameters(const std::string& log_name) {
  const Robot robot = load_robot("medarm");
  const Chain chain = robot.resolve_chain("left_arm");
  const int n = chain.dof();
  ArmExecutorParameters p = parameters(0, log_name);
  for (int i = 0; i < n; ++i) {
    p.limits.joint_names.push_back(chain.joint_names()[i]);
    p.limits.lower.push_back(chain.lower_limits()[i]);
    p.limits.upper.push_back(chain.upper_limits()[i]);
    p.limits.velocity.push_back(chain.velocity_limits()[i]);
    p.limits.acceleration.push_back(10.0);
  }
  p.observer_model =
      std::make_shared<RigidBodyModel>(*robot.model, chain.base_frame(), chain.tip_frame());
  return p;
}

RawPlan medarm_plan(const ArmExecutorParameters& p, double duration, double amplitude) {
  RawPlan plan = smooth_plan(static_cast<int>(p.limits.joint_names.size()), duration, amplitude);
  plan.joint_names = p.limits.joint_names;
  return plan;
}

// Per joint |mean| + 5 sigma of the residual over the streamed rows of a log (the calibration
// of planners/observer_scenario.hpp), and |mean| alone.
struct Calibration {
  std::vector<double> threshold, offset;
};
Calibration calibrate(const Log& log, const std::vector<std::string>& names, double sigma_factor,
                      double floor) {
  Calibration c;
  for (const std::string& name : names) {
    const auto it = std::find(log.header.begin(), log.header.end(), "residual_" + name);
    EXPECT_NE(it, log.header.end()) << name;
    const std::size_t index = static_cast<std::size_t>(it - log.header.begin());
    double sum = 0, sum2 = 0;
    long count = 0;
    for (const auto& row : log.cells) {
      if (row[1] != "plan") continue;
      const double r = std::stod(row[index]);
      sum += r, sum2 += r * r, ++count;
    }
    const double mean = sum / count, sigma = std::sqrt(std::max(0.0, sum2 / count - mean * mean));
    c.offset.push_back(std::abs(mean));
    c.threshold.push_back(std::max(floor, std::abs(mean) + sigma_factor * sigma));
  }
  return c;
}

// The 1 kHz loop (receive, master, monitors, set-points, send, simulated drives, log row,
// candump) allocates nothing once streaming.
TEST(Executor, StreamingCyclesAllocateNothing) {
  if (!test::allocation_counting_enabled())
    GTEST_SKIP() << "allocation counting is off (AddressSanitizer)";
  ArmExecutorParameters p = parameters(3, "no_alloc");
  p.candump = true;
  test::AllocationCounts at_300{0, 0}, at_900{0, 0};
  p.cycle_hook = [&](long cycle) {
    if (cycle == 300) at_300 = test::allocation_counts();
    if (cycle == 900) at_900 = test::allocation_counts();
  };
  const ArmExecutorResult r = ArmExecutor(p).run(smooth_plan(3, 1.0, 0.4));
  ASSERT_EQ(r.reason, StopReason::Finished) << r.message;
  ASSERT_GT(r.cycles, 900);
  EXPECT_EQ(at_900.news - at_300.news, 0) << "operator new calls in cycles 300..900";
  EXPECT_EQ(at_900.mallocs - at_300.mallocs, 0) << "malloc calls in cycles 300..900";
}

// The same with the observer on the measured torque and the drives carrying medarm's arm.
TEST(Executor, StreamingCyclesWithObserverAndArmAllocateNothing) {
  if (!test::allocation_counting_enabled())
    GTEST_SKIP() << "allocation counting is off (AddressSanitizer)";
  ArmExecutorParameters p = medarm_parameters("no_alloc_observer");
  test::AllocationCounts at_300{0, 0}, at_900{0, 0};
  p.cycle_hook = [&](long cycle) {
    if (cycle == 300) at_300 = test::allocation_counts();
    if (cycle == 900) at_900 = test::allocation_counts();
  };
  const ArmExecutorResult r = ArmExecutor(p).run(medarm_plan(p, 1.0, 0.3));
  ASSERT_EQ(r.reason, StopReason::Finished) << r.message;
  ASSERT_EQ(r.observer_torque, "measured");
  ASSERT_GT(r.cycles, 900);
  EXPECT_EQ(at_900.news - at_300.news, 0) << "operator new calls in cycles 300..900";
  EXPECT_EQ(at_900.mallocs - at_300.mallocs, 0) << "malloc calls in cycles 300..900";
}

TEST(Executor, ApproachMoveWhenStartIsFar) {
  ArmExecutorParameters p = parameters(2, "approach");
  p.sim.initial_positions = {0.3, -0.2};
  ArmExecutor executor(p);
  const ArmExecutorResult r = executor.run(smooth_plan(2, 0.5, 0.2));
  print(r);
  EXPECT_EQ(r.reason, StopReason::Finished) << r.message;
  EXPECT_GT(r.approach_duration, 0.0);
  expect_complete_log(r);

  ArmExecutorParameters refuse = parameters(2, "no_approach");
  refuse.sim.initial_positions = {0.3, -0.2};
  refuse.allow_approach = false;
  const ArmExecutorResult r2 = ArmExecutor(refuse).run(smooth_plan(2, 0.5, 0.2));
  print(r2);
  EXPECT_EQ(r2.reason, StopReason::StartTooFar);
  EXPECT_EQ(r2.plan_samples_streamed, 0);
  expect_complete_log(r2);
}

TEST(Executor, DriveFaultStops) {
  ArmExecutorParameters p = parameters(2, "drive_fault");
  p.sim.faults.drive_fault_joint = 1;
  p.sim.faults.drive_fault_time = 0.6;
  const ArmExecutorResult r = ArmExecutor(p).run(smooth_plan(2, 1.0, 0.4));
  print(r);
  EXPECT_EQ(r.reason, StopReason::DriveFault);
  EXPECT_LT(r.plan_samples_streamed, 1001);
  expect_complete_log(r);
  EXPECT_NE(r.message.find("j2"), std::string::npos) << r.message;
}

TEST(Executor, DroppedFeedbackTriggersWatchdog) {
  ArmExecutorParameters p = parameters(2, "drop");
  p.sim.faults.drop_feedback_joint = 0;
  p.sim.faults.drop_feedback_time = 0.5;
  const ArmExecutorResult r = ArmExecutor(p).run(smooth_plan(2, 1.0, 0.4));
  print(r);
  EXPECT_TRUE(r.reason == StopReason::FeedbackTimeout || r.reason == StopReason::HeartbeatLost)
      << stop_reason_name(r.reason);
  expect_complete_log(r);
}

TEST(Executor, DelayedFeedbackEndsStopped) {
  ArmExecutorParameters p = parameters(2, "delay");
  p.sim.faults.delay_feedback_joint = 0;
  p.sim.faults.delay_feedback_cycles = 10;
  p.following_error_limit = 0.004;  // without delay: < 0.001 rad
  // The first TPDO1 after enabling arrives 10 SYNCs late, i.e. exactly at the 10 ms watchdog:
  // a floating-point tie that depends on the bring-up's length. 20 ms keeps this test on the
  // following error (the watchdog has its own test above).
  p.feedback_timeout = 0.02;
  const ArmExecutorResult r = ArmExecutor(p).run(smooth_plan(2, 1.0, 0.6));
  print(r);
  // Feedback 10 cycles late looks like a lag of 10 ms at up to 0.94 rad/s: following error.
  EXPECT_EQ(r.reason, StopReason::FollowingError) << r.message;
  expect_complete_log(r);
}

// Bus-off: the stop commands cannot reach the drives, so the result must not claim they are
// stopped: final_state "unknown (bus off)", drives_state_known false; the master's own view is
// kept apart. The simulated drives show why: they still hold their last set-point, enabled.
TEST(Executor, BusOffStops) {
  ArmExecutorParameters p = parameters(2, "bus_off");
  p.sim.faults.bus_off_time = 0.5;
  const ArmExecutorResult r = ArmExecutor(p).run(smooth_plan(2, 1.0, 0.4));
  print(r);
  EXPECT_EQ(r.reason, StopReason::BusError);
  EXPECT_NE(r.message.find("bus-off"), std::string::npos);
  EXPECT_NE(r.message.find("unknown"), std::string::npos) << r.message;
  EXPECT_EQ(r.final_state, "unknown (bus off)");
  EXPECT_FALSE(r.drives_state_known);
  EXPECT_EQ(r.master_state, "stopped");  // what the master commanded, not what happened
  ASSERT_EQ(r.sim_drive_states.size(), 2u);
  for (const std::string& state : r.sim_drive_states) EXPECT_EQ(state, "Operation enabled");
  EXPECT_NEAR(r.stop_time, 0.5, 1.5e-3);
  expect_complete_log(r);
  std::ifstream in(r.log_csv);
  const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  EXPECT_NE(text.find("# final_state: unknown (bus off)"), std::string::npos);
  EXPECT_NE(text.find("# master_state: stopped"), std::string::npos);

  // Without a bus fault the drives are known: the same run ends "stopped", drives disabled.
  ArmExecutorParameters ok = parameters(2, "bus_ok");
  const ArmExecutorResult fine = ArmExecutor(ok).run(smooth_plan(2, 0.3, 0.1));
  EXPECT_EQ(fine.reason, StopReason::Finished) << fine.message;
  EXPECT_TRUE(fine.drives_state_known);
  EXPECT_EQ(fine.final_state, "stopped");
  for (const std::string& state : fine.sim_drive_states) EXPECT_EQ(state, "Switch on disabled");
}

TEST(Executor, MalformedFramesAreIgnored) {
  ArmExecutorParameters p = parameters(2, "malformed");
  p.sim.faults.malformed_from = 0.3;
  const ArmExecutorResult r = ArmExecutor(p).run(smooth_plan(2, 0.5, 0.3));
  print(r);
  EXPECT_EQ(r.reason, StopReason::Finished) << r.message;
  EXPECT_GT(r.malformed_received, 100);
  expect_complete_log(r);
}

// A push the joint's motor cannot hold (80 N m against its 0.05 N m/A x 10 A x 100 = 50 N m):
// a real external torque on the simulated drive drives the joint off its path; without an
// inertial model (no observer) the following-error monitor stops it.
TEST(Executor, OverpoweringExternalTorqueStopsOnFollowingError) {
  ArmExecutorParameters p = parameters(2, "collision");
  p.sim.faults.collision_joint = 0;
  p.sim.faults.collision_time = 0.5;
  p.sim.faults.collision_torque = -80.0;
  const ArmExecutorResult r = ArmExecutor(p).run(smooth_plan(2, 1.0, 0.4));
  print(r);
  EXPECT_FALSE(r.observer_enabled);
  EXPECT_EQ(r.reason, StopReason::FollowingError) << r.message;
  EXPECT_EQ(r.stop_joint, 0);
  EXPECT_LT(r.stop_value, 0.0);  // pushed back, behind the set-point
  EXPECT_GT(r.stop_time, 0.5);
  expect_complete_log(r);
}

// medarm's left arm (8 joints, torso included) carried by the simulated drives (gravity,
// coupling), the observer on the MEASURED joint torque. Thresholds calibrated on one free-motion
// run; another free-motion plan raises no alarm; a real external torque stepping onto a joint
// at t = 0.6 s (15 N m on left_joint3, -5 N m on left_joint6) is detected within the
// first-order observer's expected delay, on that joint, and the log says why.
TEST(Executor, MeasuredTorqueObserverDetectsARealExternalTorqueOnMedarm) {
  ArmExecutorParameters p = medarm_parameters("observer_calibration");
  const int n = static_cast<int>(p.limits.joint_names.size());
  const double dt = p.sample_period;
  p.observer_threshold = {1e6};  // calibration: never trigger
  const ArmExecutorResult calibration = ArmExecutor(p).run(medarm_plan(p, 1.0, 0.3));
  print(calibration);
  ASSERT_EQ(calibration.reason, StopReason::Finished) << calibration.message;
  EXPECT_TRUE(calibration.observer_enabled);
  EXPECT_EQ(calibration.observer_torque, "measured");
  const Calibration cal = calibrate(read_log(calibration.log_csv), p.limits.joint_names, 5.0, 0.5);
  for (int j = 0; j < n; ++j)
    std::printf("  %s: offset %.3f N m, threshold %.3f N m\n", p.limits.joint_names[j].c_str(),
                cal.offset[j], cal.threshold[j]);

  // No false alarm on another collision-free plan (slower, larger), with those thresholds.
  p.observer_threshold = cal.threshold;
  p.log_dir += "_free";
  const ArmExecutorResult free_motion = ArmExecutor(p).run(medarm_plan(p, 1.5, 0.4));
  print(free_motion);
  EXPECT_EQ(free_motion.reason, StopReason::Finished) << free_motion.message;
  EXPECT_LT(free_motion.max_observer_ratio, 1.0);
  std::printf("  free motion: max |r| / threshold %.3f\n", free_motion.max_observer_ratio);

  // left_joint3 pushed forward by 15 N m, left_joint6 (the light wrist) back by 5 N m.
  const std::string base_dir = p.log_dir;
  const std::vector<std::pair<int, double>> pushes = {{3, 15.0}, {6, -5.0}};
  for (const auto& [pushed, torque] : pushes) {
    SCOPED_TRACE(p.limits.joint_names[pushed]);
    const double onset = 0.6;
    p.sim.faults.collision_joint = pushed;
    p.sim.faults.collision_time = onset;
    p.sim.faults.collision_torque = torque;
    p.log_dir = base_dir + "_collision_" + std::to_string(pushed);
    const ArmExecutorResult hit = ArmExecutor(p).run(medarm_plan(p, 1.0, 0.3));
    print(hit);
    ASSERT_EQ(hit.reason, StopReason::Collision) << hit.message;
    EXPECT_EQ(hit.stop_joint, pushed) << hit.message;
    EXPECT_NE(hit.message.find(p.limits.joint_names[pushed]), std::string::npos) << hit.message;
    EXPECT_NE(hit.message.find("measured torque"), std::string::npos) << hit.message;
    EXPECT_GT(hit.stop_value * torque, 0.0);  // r estimates the external torque, sign included
    // Expected delay: the first-order step response torque (1 - exp(-K t)) reaching the
    // threshold plus the residual's calibrated offset (worst sign), plus the feedback latency (the
    // TPDO of a SYNC reaches the host one cycle later, the torque is the mean over the cycle
    // before the SYNC): 2 cycles.
    double crossing = 0.0;
    while (std::abs(torque) * momentum_observer_step_response(MomentumObserverKind::FirstOrder,
                                                              p.observer_gain, 0, 0, crossing) <
           cal.threshold[pushed] + cal.offset[pushed])
      crossing += 1e-4;
    const double expected = crossing + 2 * dt;
    // ... and no earlier than the step response can reach the threshold with the offset
    // helping (best sign, no latency): the stop is caused by the torque, not by noise.
    double earliest = 0.0;
    while (std::abs(torque) * momentum_observer_step_response(MomentumObserverKind::FirstOrder,
                                                              p.observer_gain, 0, 0, earliest) <
           cal.threshold[pushed] - cal.offset[pushed])
      earliest += 1e-4;
    const double delay = hit.stop_time - onset;
    std::printf(
        "  detection delay %.1f ms (expected %.1f..%.1f ms: step crossing %.1f ms + 2 "
        "cycles), threshold %.2f N m, torque %.1f N m\n",
        1e3 * delay, 1e3 * earliest, 1e3 * (expected + dt), 1e3 * crossing, cal.threshold[pushed],
        torque);
    EXPECT_GE(delay, earliest - 1e-4);
    EXPECT_LE(delay, expected + dt + 1e-9);  // one cycle of slack for the sampling grid
    expect_complete_log(hit);
    std::ifstream in(hit.log_csv);
    const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    EXPECT_NE(text.find("# collision: joint " + p.limits.joint_names[pushed]), std::string::npos);
    EXPECT_NE(text.find("# observer_torque: measured"), std::string::npos);
    // The log's first stop row is the cycle the observer triggered.
    const Log log = read_log(hit.log_csv);
    double t_stop = -1;
    for (const auto& row : log.cells)
      if (row[1] == "ramp" || row[1] == "quick-stop") {
        t_stop = std::stod(row[0]);
        break;
      }
    EXPECT_NEAR(t_stop, hit.stop_time, 1e-9);
    // The push is real on the drive: its loop answers with motor torque against it, which the
    // log's measured joint torque of that joint shows (before the onset vs at the stop).
    const auto column =
        std::find(log.header.begin(), log.header.end(), "torque_" + p.limits.joint_names[pushed]) -
        log.header.begin();
    double before = std::nan(""), at_stop = std::nan("");
    for (const auto& row : log.cells) {
      const double t = std::stod(row[0]);
      if (t <= onset - dt + 1e-9) before = std::stod(row[column]);
      if (std::abs(t - hit.stop_time) < 1e-9) at_stop = std::stod(row[column]);
    }
    std::printf("  measured torque on %s: %.2f N m before, %.2f N m at the stop\n",
                p.limits.joint_names[pushed].c_str(), before, at_stop);
    EXPECT_LT((at_stop - before) / torque, -0.3);  // against the push
  }
}

// Without torque feedback mapped (4-byte TPDO2) the observer falls back to the model torque of
// the commanded acceleration and says so; free motion raises no alarm with the default
// threshold.
TEST(Executor, ObserverFallsBackToModelTorqueWithoutTorqueFeedback) {
  ArmExecutorParameters p = medarm_parameters("observer_model");
  p.torque_feedback = false;
  const ArmExecutorResult r = ArmExecutor(p).run(medarm_plan(p, 1.0, 0.3));
  print(r);
  EXPECT_EQ(r.reason, StopReason::Finished) << r.message;
  EXPECT_EQ(r.observer_torque, "model");
  EXPECT_NE(r.observer_note.find("no torque feedback"), std::string::npos) << r.observer_note;
  EXPECT_LT(r.max_observer_ratio, 1.0);
  expect_complete_log(r);
  // The limitation of the fallback, documented: the model torque sees only what disturbs the
  // motion, so a 15 N m push that the stiff drive holds (the measured-torque test above stops
  // on it in 7 ms) leaves a residual of a few % of the threshold and the plan runs to its end.
  p.sim.faults.collision_joint = 3;
  p.sim.faults.collision_time = 0.6;
  p.sim.faults.collision_torque = 15.0;
  p.log_dir += "_collision";
  const ArmExecutorResult pushed = ArmExecutor(p).run(medarm_plan(p, 1.0, 0.3));
  print(pushed);
  std::printf("  model torque, 15 N m push: max |r| / threshold %.3f\n", pushed.max_observer_ratio);
  EXPECT_EQ(pushed.reason, StopReason::Finished) << pushed.message;
  EXPECT_LT(pushed.max_observer_ratio, 0.2);
  EXPECT_EQ(pushed.final_state, "stopped");
  expect_complete_log(pushed);
}

TEST(Executor, OperatorStopRampsWithinDeceleration) {
  ArmExecutorParameters p = parameters(2, "operator");
  p.sim.paced = true;
  p.stop_deceleration = 4.0;
  std::atomic<bool> stop{false};
  p.stop_flag = &stop;
  std::thread operator_thread([&] {
    std::this_thread::sleep_for(std::chrono::milliseconds(900));  // bring-up + half the plan
    stop = true;
  });
  const ArmExecutorResult r = ArmExecutor(p).run(smooth_plan(2, 1.5, 0.8));
  operator_thread.join();
  print(r);
  EXPECT_EQ(r.reason, StopReason::OperatorStop);
  EXPECT_LE(r.max_stop_deceleration, 4.0 * (1 + 1e-6));
  expect_complete_log(r);
  // The log's ramp rows: commanded velocity goes to zero.
  const Log log = read_log(r.log_csv);
  int ramp_rows = 0;
  for (const auto& row : log.cells) ramp_rows += row[1] == "ramp";
  EXPECT_GT(ramp_rows, 0);
}

// The non-simulated path (master on CLOCK_MONOTONIC, transport from open_transport): the
// executor on `virtual:NAME`, the drives in a thread of their own stepping on wall-clock time.
// Timeouts are generous because the two loops are not synchronised on a shared machine.
TEST(Executor, RealTransportPathOnNamedVirtualBus) {
  struct Sink : FrameSink {
    Transport* endpoint = nullptr;
    void emit(const Frame& frame) override { endpoint->send(frame); }
  };
  std::atomic<bool> quit{false};
  std::unique_ptr<Transport> endpoint = VirtualBus::named("exec-remote")->open_endpoint("drives");
  std::thread drives_thread([&] {
    std::vector<std::unique_ptr<SimulatedCia402Drive>> drives;
    for (int i = 0; i < 2; ++i) {
      SimulatedCia402DriveConfig c;
      c.node_id = i + 1;
      c.motor = SimulatedCia402Drive::default_motor();
      c.initial_position = 0.1 * i;
      drives.push_back(std::make_unique<SimulatedCia402Drive>(c));
    }
    Sink sink;
    sink.endpoint = endpoint.get();
    const double t0 = monotonic_time_s();
    double last = 0.0;
    while (!quit) {
      std::this_thread::sleep_for(std::chrono::microseconds(500));
      const double t = monotonic_time_s() - t0;
      Frame f;
      while (endpoint->receive(f, 0.0) == TransportStatus::Ok)
        for (auto& d : drives) d->on_frame(f);
      for (auto& d : drives) d->step(last, t - last, sink);
      last = t;
    }
  });
  ArmExecutorParameters p = parameters(2, "virtual_named");
  p.bus = "virtual:exec-remote";
  // The drives run on their own wall-clock thread here: generous limits, so a loaded test
  // machine (a drive thread late by tens of milliseconds) does not end the run early. What this
  // test checks is the transport path, not the monitors (the tests above do that).
  p.feedback_timeout = 1.0;
  p.following_error_limit = 0.5;
  p.master.heartbeat_timeout = 2.0;
  p.master.boot_timeout = 2.0;
  p.master.sdo_timeout = 2.0;
  p.master.nmt_start_timeout = 2.0;
  p.master.enable_timeout = 2.0;
  p.bring_up_timeout = 10.0;
  const ArmExecutorResult r = ArmExecutor(p).run(smooth_plan(2, 0.5, 0.2));
  quit = true;
  drives_thread.join();
  print(r);
  EXPECT_EQ(r.reason, StopReason::Finished) << r.message;
  expect_complete_log(r);
}

}  // namespace
}  // namespace trajcal::can
