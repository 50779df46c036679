// ArmExecutor against simulated CiA 402 drives on the virtual bus: plan validation before any
// enabling frame, the 1 kHz loop to Finished, every fault path ending in a stop with a complete
// log that says why. No wall-clock assertion (jitter figures are only printed).
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>
#include <thread>

#include "hardware/cia402.hpp"
#include "hardware/executor.hpp"
#include "hardware/simulated_drives.hpp"
#include "hardware/virtual_bus.hpp"
#include "problems/error.hpp"
#include "problems/robot.hpp"
#include "tests/support/allocation_counter.hpp"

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

struct Log {
  std::string stop_reason;
  long rows = 0;
  long declared_cycles = -1;
  bool has_end = false;
  std::vector<std::string> header;
  std::vector<std::vector<std::string>> cells;
};

Log read_log(const std::string& path) {
  Log log;
  std::ifstream in(path);
  EXPECT_TRUE(in) << path;
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("# stop_reason: ", 0) == 0) log.stop_reason = line.substr(15);
    if (line.rfind("# cycles: ", 0) == 0) log.declared_cycles = std::stol(line.substr(10));
    if (line.rfind("# end: ", 0) == 0) log.has_end = true;
    if (line.empty() || line[0] == '#') continue;
    std::vector<std::string> cells;
    std::stringstream ss(line);
    std::string cell;
    while (std::getline(ss, cell, ',')) cells.push_back(cell);
    if (log.header.empty()) {
      log.header = cells;
    } else {
      ++log.rows;
      log.cells.push_back(cells);
    }
  }
  return log;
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
  const ArmExecutorResult r = ArmExecutor(p).run(smooth_plan(2, 1.0, 0.6));
  print(r);
  // Feedback 10 cycles late looks like a lag of 10 ms at up to 0.94 rad/s: following error.
  EXPECT_EQ(r.reason, StopReason::FollowingError) << r.message;
  expect_complete_log(r);
}

TEST(Executor, BusOffStops) {
  ArmExecutorParameters p = parameters(2, "bus_off");
  p.sim.faults.bus_off_time = 0.5;
  const ArmExecutorResult r = ArmExecutor(p).run(smooth_plan(2, 1.0, 0.4));
  print(r);
  EXPECT_EQ(r.reason, StopReason::BusError);
  EXPECT_NE(r.message.find("bus-off"), std::string::npos);
  expect_complete_log(r);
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

TEST(Executor, EmulatedCollisionStopsOnFollowingError) {
  ArmExecutorParameters p = parameters(2, "collision");
  p.sim.faults.collision_joint = 0;
  p.sim.faults.collision_time = 0.5;
  p.sim.faults.collision_rate = 1.0;
  const ArmExecutorResult r = ArmExecutor(p).run(smooth_plan(2, 1.0, 0.4));
  print(r);
  EXPECT_EQ(r.reason, StopReason::FollowingError) << r.message;
  expect_complete_log(r);
}

// medarm's left arm with its inertials: the observer runs; a free-motion plan gives no alarm,
// the emulated collision is caught by the observer before the following error grows to 1 rad.
TEST(Executor, ObserverDetectsEmulatedCollisionOnMedarm) {
  const Robot robot = load_robot("medarm");
  const Chain chain = robot.resolve_chain("left_arm");
  const int n = chain.dof();
  ArmExecutorParameters p = parameters(0, "observer");
  for (int i = 0; i < n; ++i) {
    p.limits.joint_names.push_back(chain.joint_names()[i]);
    p.limits.lower.push_back(chain.lower_limits()[i]);
    p.limits.upper.push_back(chain.upper_limits()[i]);
    p.limits.velocity.push_back(chain.velocity_limits()[i]);
    p.limits.acceleration.push_back(10.0);
  }
  p.observer_model =
      std::make_shared<RigidBodyModel>(*robot.model, chain.base_frame(), chain.tip_frame());
  p.following_error_limit = 1.0;
  RawPlan plan = smooth_plan(n, 1.0, 0.3);
  plan.joint_names = p.limits.joint_names;
  const ArmExecutorResult free_motion = ArmExecutor(p).run(plan);
  print(free_motion);
  EXPECT_TRUE(free_motion.observer_enabled);
  EXPECT_EQ(free_motion.reason, StopReason::Finished) << free_motion.message;

  p.sim.faults.collision_joint = 2;
  p.sim.faults.collision_time = 0.6;
  p.sim.faults.collision_rate = 0.5;
  p.log_dir += "_collision";
  const ArmExecutorResult hit = ArmExecutor(p).run(plan);
  print(hit);
  EXPECT_EQ(hit.reason, StopReason::Collision) << hit.message;
  // The momentum error couples through D(q): the first joint over its threshold (often the
  // torso, which carries the arm) is named, not necessarily the pushed one.
  EXPECT_NE(hit.message.find("collision observer"), std::string::npos) << hit.message;
  // Detected after the push starts (t = 0.6 s simulated) and within the observer's delay.
  const Log log = read_log(hit.log_csv);
  double t_stop = -1;
  for (const auto& row : log.cells)
    if (row[1] == "ramp" || row[1] == "quick-stop") {
      t_stop = std::stod(row[0]);
      break;
    }
  EXPECT_GE(t_stop, 0.6);
  EXPECT_LE(t_stop, 0.65);
  expect_complete_log(hit);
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
