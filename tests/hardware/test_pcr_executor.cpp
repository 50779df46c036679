// PcrExecutor against the simulated PCR (ODRI boards + rod-model arms + tracker) on the virtual
// bus: reference validation before any frame, the 1 kHz loop to Finished with tracking errors
// comparable to the offline closed loop (`pcr track`), and every fault path ending stopped with
// a complete log that says why. Simulated time only (sim.paced = false): no wall-clock assertion.
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>

#include "hardware/odri_protocol.hpp"
#include "hardware/pcr_executor.hpp"
#include "hardware/simulated_pcr.hpp"
#include "hardware/virtual_bus.hpp"
#include "planners/pcr_sim.hpp"
#include "problems/error.hpp"
#include "problems/robot.hpp"
#include "tests/support/allocation_counter.hpp"
#include "tests/support/executor_log.hpp"

namespace trajcal::can {
namespace {

namespace fs = std::filesystem;

const PcrModel& pcr() {
  static const PcrModel model(load_pcr("pcr"));
  return model;
}

PcrExecutorParameters parameters(const std::string& log_name,
                                 PcrControllerKind controller = PcrControllerKind::PrismaticPid) {
  PcrExecutorParameters p;
  p.control.controller = controller;
  p.realtime = false;
  p.sim.paced = false;  // simulated time only: fast and deterministic
  p.log_dir = (fs::temp_directory_path() / ("trajcal_pcr_exec_" + log_name)).string();
  fs::remove_all(p.log_dir);
  return p;
}

// A short line in the middle of the workspace: 11 waypoints, 0.2 s apart (2 s).
PcrExecutionReference short_line() {
  PcrExecutionReference r;
  r.reference.name = "short-line";
  for (int k = 0; k <= 10; ++k) r.reference.waypoints.emplace_back(0.20 + 0.01 * k, 0.30);
  r.reference.waypoint_period = 0.2;
  r.source = "short-line";
  return r;
}

using Log = test::ExecutorLog;
Log read_log(const std::string& path) {
  return test::read_executor_log(path);
}

int column(const Log& log, const std::string& name) {
  return log.column(name);
}

Log expect_complete_log(const PcrExecutorResult& r) {
  EXPECT_FALSE(r.log_csv.empty());
  EXPECT_TRUE(fs::exists(r.log_csv));
  Log log = read_log(r.log_csv);
  EXPECT_EQ(log.stop_reason, pcr_stop_reason_name(r.reason));
  EXPECT_EQ(log.declared_cycles, r.cycles);
  EXPECT_EQ(log.rows, r.cycles);  // one row per executed cycle
  EXPECT_TRUE(log.has_end);
  if (log.rows > 0) {
    // Ends disabled with zero current commanded.
    const auto& last = log.cells.back();
    EXPECT_EQ(last[column(log, "phase")], "disable");
    EXPECT_DOUBLE_EQ(std::stod(last[column(log, "cmd_current0_A")]), 0.0);
    EXPECT_DOUBLE_EQ(std::stod(last[column(log, "cmd_current1_A")]), 0.0);
  }
  return log;
}

void print(const PcrExecutorResult& r) {
  std::printf(
      "  [%s] %s; final %s, commander %s (%s); cycles %ld (tracking %ld); RMSE %.2f mm, max %.2f "
      "mm; max current %.2f A; stop %.3f s, rest speed %.3f rad/s; frames %ld/%ld, malformed "
      "%ld, unknown %ld; overhead mean %.1f us\n",
      pcr_stop_reason_name(r.reason), r.message.c_str(), r.final_state.c_str(),
      to_string(r.commander_state), to_string(r.commander_termination), r.cycles, r.tracking_cycles,
      r.tracking_rmse * 1e3, r.tracking_max_error * 1e3, r.max_current, r.stop_duration,
      r.rest_speed_at_disable, r.frames_sent, r.frames_received, r.malformed_received,
      r.unknown_received, r.overhead_mean_us);
}

fs::path write_file(const std::string& name, const std::string& text) {
  const fs::path path = fs::temp_directory_path() / name;
  std::ofstream(path) << text;
  return path;
}

// --- validation --------------------------------------------------------------------------------

TEST(PcrExecutorValidation, LoadsNamesAndCsvFiles) {
  const PcrExecutionReference circle = load_pcr_execution_reference("circle", 0.2);
  EXPECT_EQ(circle.reference.waypoints.size(), 50u);
  EXPECT_DOUBLE_EQ(circle.reference.waypoint_period, 0.2);
  const fs::path xy = write_file("trajcal_pcr_ref_xy.csv", "x,y\n0.2,0.3\n0.21,0.3\n0.22,0.31\n");
  const PcrExecutionReference a = load_pcr_execution_reference(xy.string(), 0.1);
  ASSERT_EQ(a.reference.waypoints.size(), 3u);
  EXPECT_DOUBLE_EQ(a.reference.waypoint_period, 0.1);
  EXPECT_EQ(a.lines, (std::vector<int>{2, 3, 4}));
  const fs::path txy =
      write_file("trajcal_pcr_ref_txy.csv", "t,x,y\n0,0.2,0.3\n0.5,0.21,0.3\n1.0,0.22,0.3\n");
  EXPECT_DOUBLE_EQ(load_pcr_execution_reference(txy.string(), 0.2).reference.waypoint_period, 0.5);
  validate_pcr_reference(pcr(), a, {});
}

TEST(PcrExecutorValidation, RefusalsNameFileLineAndArm) {
  const auto message = [](const std::string& name, const std::string& text) -> std::string {
    const fs::path path = write_file(name, text);
    try {
      validate_pcr_reference(pcr(), load_pcr_execution_reference(path.string(), 0.2), {});
    } catch (const Error& e) {
      return e.what();
    }
    return "";
  };
  const std::string nan = message("trajcal_pcr_nan.csv", "x,y\n0.2,0.3\n0.21,nan\n");
  EXPECT_NE(nan.find("trajcal_pcr_nan.csv:3"), std::string::npos) << nan;
  const std::string far = message("trajcal_pcr_far.csv", "x,y\n0.2,0.3\n0.21,0.3\n0.25,0.9\n");
  EXPECT_NE(far.find("trajcal_pcr_far.csv:4"), std::string::npos) << far;
  EXPECT_NE(far.find("unreachable"), std::string::npos) << far;
  EXPECT_NE(far.find("arm"), std::string::npos) << far;
  const std::string jump = message("trajcal_pcr_jump.csv", "x,y\n0.2,0.3\n0.21,0.3\n0.40,0.3\n");
  EXPECT_NE(jump.find("trajcal_pcr_jump.csv:4"), std::string::npos) << jump;
  EXPECT_NE(jump.find("discontinuous"), std::string::npos) << jump;
  const std::string uneven =
      message("trajcal_pcr_uneven.csv", "t,x,y\n0,0.2,0.3\n0.2,0.21,0.3\n0.5,0.22,0.3\n");
  EXPECT_NE(uneven.find("trajcal_pcr_uneven.csv:4"), std::string::npos) << uneven;
  EXPECT_NE(uneven.find("uniform"), std::string::npos) << uneven;
  const std::string columns = message("trajcal_pcr_columns.csv", "a,b\n0.2,0.3\n0.21,0.3\n");
  EXPECT_NE(columns.find("x,y"), std::string::npos) << columns;
  PcrExecutionReference fast = short_line();
  fast.reference.waypoint_period = 1e-4;  // below the 1 ms control period
  EXPECT_THROW(validate_pcr_reference(pcr(), fast, {}), Error);
}

// Records every frame on the bus, to prove nothing was sent.
struct BusSpy {
  explicit BusSpy(std::shared_ptr<VirtualBus> bus) : endpoint(bus->open_endpoint("spy")) {}
  long count() {
    Frame f;
    while (endpoint->receive(f, 0.0) == TransportStatus::Ok) ++frames;
    return frames;
  }
  std::unique_ptr<Transport> endpoint;
  long frames = 0;
};

TEST(PcrExecutor, RejectedReferenceSendsNothing) {
  for (int variant = 0; variant < 2; ++variant) {
    PcrExecutorParameters p = parameters("rejected" + std::to_string(variant));
    p.sim.bus = std::make_shared<VirtualBus>("pcr-spy-bus");
    BusSpy spy(p.sim.bus);
    PcrExecutionReference ref = short_line();
    if (variant == 0)
      ref.reference.waypoints[4].y() = std::numeric_limits<double>::quiet_NaN();
    else
      ref.reference.waypoints[6] = Eigen::Vector2d(0.25, 0.9);  // beyond both arms
    const PcrExecutorResult r = PcrExecutor(pcr(), p).run(ref);
    print(r);
    EXPECT_EQ(r.reason, PcrStopReason::PlanRejected);
    EXPECT_NE(r.message.find(variant == 0 ? "waypoint 4" : "waypoint 6"), std::string::npos)
        << r.message;
    EXPECT_EQ(r.cycles, 0);
    EXPECT_EQ(spy.count(), 0);
    expect_complete_log(r);
  }
}

// --- normal runs -------------------------------------------------------------------------------

// The executor's closed loop over CAN against the offline closed loop of `pcr track` on the same
// reference and parameters: the same controllers and commander, so comparable errors (the bus
// adds one cycle of feedback delay, Q24 quantisation and the missing tendon-load coupling).
TEST(PcrExecutor, TracksLikeTheOfflineClosedLoop) {
  PcrReference hline = make_pcr_reference(PcrReferenceKind::HorizontalLine);
  PcrExecutionReference ref;
  ref.reference = hline;
  ref.source = "hline";
  for (PcrControllerKind c : {PcrControllerKind::ModelBased, PcrControllerKind::PrismaticPid}) {
    PcrExecutorParameters p = parameters(std::string("track_") + to_string(c), c);
    p.candump = c == PcrControllerKind::ModelBased;
    const PcrExecutorResult r = PcrExecutor(pcr(), p).run(ref);
    print(r);
    PcrSimParameters offline = p.control;
    const PcrTrackResult sim = run_pcr_reference(pcr(), hline, offline);
    std::printf("  offline %s: RMSE %.2f mm, max %.2f mm\n", to_string(c), sim.rmse * 1e3,
                sim.max_error * 1e3);
    ASSERT_EQ(r.reason, PcrStopReason::Finished) << r.message;
    EXPECT_EQ(r.commander_termination, PcrTermination::TrackingFinished);
    EXPECT_EQ(r.final_state, "stopped");
    EXPECT_NEAR(r.tracking_cycles * 1e-3, hline.duration(), 0.05);
    // The simulated robot is the offline simulator's plant (rod model, tendon load on the
    // motors, friction, tracker): the figures agree closely (model 1.17 vs 1.17 mm, pid 25.74
    // vs 25.71 mm here).
    EXPECT_LE(r.tracking_rmse, 1.2 * sim.rmse + 0.001);
    EXPECT_GE(r.tracking_rmse, 0.8 * sim.rmse - 0.001);
    if (c == PcrControllerKind::ModelBased) {
      EXPECT_LT(r.tracking_rmse, 0.005);  // `pcr track`'s model controller: 1.0-1.8 mm
    } else {
      EXPECT_LT(r.tracking_rmse, 0.15);  // the P-type laws lag (26-82 mm offline)
    }
    EXPECT_LE(r.max_current, 2.5 + 1e-9);
    EXPECT_EQ(r.malformed_received, 0);
    const Log log = expect_complete_log(r);
    // The brake phase brings every motor to rest (its last row); then the current ramp takes
    // away the holding current against the tendon tension (the simulated motors carry it,
    // SimulatedOdriBoard::set_load_torque), so the bent arms back-drive the motors a little
    // before the disable: ~3 rad/s at the motor (0.05 rad/s at the spindle) after the 15 ms ramp.
    const int phase_column = column(log, "phase");
    int last_brake = -1;
    for (std::size_t k = 0; k < log.cells.size(); ++k)
      if (log.cells[k][phase_column] == "brake") last_brake = static_cast<int>(k);
    ASSERT_GE(last_brake, 0);
    for (int i = 0; i < pcr().num_arms(); ++i)
      EXPECT_LT(std::abs(std::stod(
                    log.cells[last_brake][column(log, "qdot" + std::to_string(i) + "_rad_s")])),
                p.rest_speed)
          << "motor " << i;
    EXPECT_LT(r.rest_speed_at_disable, 5.0 * p.rest_speed);
    // The commander went through its reference states, in order.
    bool starting = false, holding = false, tracking = false;
    for (const auto& row : log.cells) {
      const std::string& s = row[column(log, "commander_state")];
      starting = starting || s == to_string(PcrCommanderState::ReferenceStarting);
      holding = holding || (starting && s == to_string(PcrCommanderState::Holding));
      tracking = tracking || (holding && s == to_string(PcrCommanderState::ReferenceTracking));
    }
    EXPECT_TRUE(starting && holding && tracking);
    if (p.candump) {
      ASSERT_TRUE(fs::exists(r.candump_log));
      EXPECT_GT(fs::file_size(r.candump_log), 10000u);
    }
  }
}

// The loop (receive, masters, tracker, commander + controller + motor loops, send, simulated
// robot, log row) allocates nothing, tracking and stopping.
TEST(PcrExecutor, StreamingCyclesAllocateNothing) {
  if (!test::allocation_counting_enabled())
    GTEST_SKIP() << "allocation counting is off (AddressSanitizer)";
  for (PcrControllerKind c : {PcrControllerKind::ModelBased, PcrControllerKind::DifferentialCc}) {
    PcrExecutorParameters p = parameters(std::string("no_alloc_") + to_string(c), c);
    p.candump = true;
    std::atomic<bool> stop{false};
    p.stop_flag = &stop;
    test::AllocationCounts first{0, 0}, last{0, 0};
    long last_cycle = 0;
    // The differential CC reaches the reference's start later (straight arms at home are its
    // singularity): tracking from ~4.9 s, the model-based controller from ~3.1 s.
    const long stop_cycle = c == PcrControllerKind::ModelBased ? 4000 : 5500;
    p.cycle_hook = [&](long cycle) {
      if (cycle == 2000) first = test::allocation_counts();
      if (cycle == stop_cycle) stop = true;  // tracking by then; the controlled stop follows
      if (cycle >= 2000) {
        last = test::allocation_counts();
        last_cycle = cycle;
      }
    };
    const PcrExecutorResult r = PcrExecutor(pcr(), p).run(short_line());
    print(r);
    ASSERT_GT(last_cycle, stop_cycle + 50);
    EXPECT_EQ(r.reason, PcrStopReason::OperatorStop) << r.message;
    EXPECT_GT(r.tracking_cycles, 0);
    EXPECT_EQ(last.news - first.news, 0) << "operator new calls in cycles 2000.." << last_cycle;
    EXPECT_EQ(last.mallocs - first.mallocs, 0) << "malloc calls in cycles 2000.." << last_cycle;
  }
}

// --- faults ------------------------------------------------------------------------------------

TEST(PcrExecutor, DroppedFeedbackTripsTheWatchdog) {
  PcrExecutorParameters p = parameters("dropped");
  p.sim.faults.drop_feedback_time = 3.0;
  const PcrExecutorResult r = PcrExecutor(pcr(), p).run(short_line());
  print(r);
  EXPECT_EQ(r.reason, PcrStopReason::FeedbackTimeout);
  EXPECT_NE(r.message.find("no position frame"), std::string::npos) << r.message;
  EXPECT_EQ(r.final_state, "fault");
  EXPECT_EQ(r.commander_state, PcrCommanderState::Error);
  // Seen within the watchdog (20 ms) plus a cycle, then the stop sequence.
  EXPECT_NEAR(r.cycles * 1e-3, 3.0 + p.feedback_timeout + 0.012, 0.004);
  expect_complete_log(r);
}

TEST(PcrExecutor, BoardErrorLatchedStops) {
  PcrExecutorParameters p = parameters("board_error");
  p.sim.faults.board_error_time = 3.2;
  p.sim.faults.board_error = odri::ErrorCode::CriticalTemperature;
  const PcrExecutorResult r = PcrExecutor(pcr(), p).run(short_line());
  print(r);
  EXPECT_EQ(r.reason, PcrStopReason::BoardError);
  EXPECT_NE(r.message.find("error 3"), std::string::npos) << r.message;
  EXPECT_EQ(r.final_state, "fault");
  // The status comes at 1 Hz: the error is seen at the next status frame.
  EXPECT_LE(r.cycles * 1e-3, 3.2 + 1.0 + 0.02);
  const Log log = expect_complete_log(r);
  EXPECT_EQ(log.cells.back()[column(log, "board_errors")], "0x003");
}

TEST(PcrExecutor, BusOffStops) {
  PcrExecutorParameters p = parameters("bus_off");
  p.sim.faults.bus_off_time = 3.0;
  const PcrExecutorResult r = PcrExecutor(pcr(), p).run(short_line());
  print(r);
  EXPECT_EQ(r.reason, PcrStopReason::BusError);
  EXPECT_NE(r.message.find("bus-off"), std::string::npos) << r.message;
  EXPECT_LE(r.cycles * 1e-3, 3.0 + 0.02);
  // The stop frames never reached the boards: not claimed stopped.
  EXPECT_FALSE(r.boards_state_known);
  EXPECT_EQ(r.final_state, "unknown (bus off)");
  EXPECT_FALSE(r.master_state.empty());
  expect_complete_log(r);
}

TEST(PcrExecutor, MalformedAndUnknownFramesAreCountedAndIgnored) {
  PcrExecutorParameters p = parameters("malformed");
  p.sim.faults.malformed_from = 1.5;
  const PcrExecutorResult r = PcrExecutor(pcr(), p).run(short_line());
  print(r);
  EXPECT_EQ(r.reason, PcrStopReason::Finished) << r.message;
  EXPECT_GT(r.malformed_received, 1000);
  EXPECT_GT(r.unknown_received, 1000);
  EXPECT_NEAR(r.malformed_received, r.unknown_received, 2);
  expect_complete_log(r);
}

TEST(PcrExecutor, OperatorStopBringsTheMotorsToRest) {
  PcrExecutorParameters p = parameters("operator");
  std::atomic<bool> stop{false};
  p.stop_flag = &stop;
  long stop_cycle = -1;
  p.cycle_hook = [&](long cycle) {
    if (cycle == 2300) {
      stop = true;
      stop_cycle = cycle;
    }
  };
  const PcrExecutorResult r = PcrExecutor(pcr(), p).run(short_line());
  print(r);
  EXPECT_EQ(r.reason, PcrStopReason::OperatorStop);
  EXPECT_EQ(r.final_state, "stopped");
  EXPECT_LT(r.rest_speed_at_disable, p.rest_speed);
  EXPECT_GT(r.stop_duration, 0.0);
  EXPECT_LE(r.stop_duration, p.stop_timeout + 2.5 / p.current_ramp_rate + 0.01);
  const Log log = expect_complete_log(r);
  // The currents ramp down to zero, never faster than current_ramp_rate.
  const int cmd0 = column(log, "cmd_current0_A"), phase = column(log, "phase");
  double previous = 0.0;
  bool ramp = false;
  for (const auto& row : log.cells) {
    const double c = std::stod(row[cmd0]);
    if (row[phase] == "ramp") {
      if (ramp) {
        EXPECT_LE(std::abs(c - previous), p.current_ramp_rate * 1e-3 + 1e-9);
      }
      ramp = true;
    }
    previous = c;
  }
  EXPECT_TRUE(ramp);
  EXPECT_GT(stop_cycle, 0);
}

TEST(PcrExecutor, TrackerLostEndsWithTheCommandersCause) {
  PcrExecutorParameters p = parameters("tracker_lost");
  p.sim.faults.tracker_lost_from = 3.0;
  const PcrExecutorResult r = PcrExecutor(pcr(), p).run(short_line());
  print(r);
  EXPECT_EQ(r.reason, PcrStopReason::Commander);
  EXPECT_EQ(r.commander_termination, PcrTermination::TrackerLost);
  EXPECT_NE(r.message.find("tracker lost"), std::string::npos) << r.message;
  EXPECT_EQ(r.final_state, "stopped");
  const Log log = expect_complete_log(r);
  EXPECT_EQ(log.comments.at("commander_termination"), to_string(PcrTermination::TrackerLost));
}

TEST(PcrExecutor, BlockedEndEffectorStalls) {
  PcrExecutorParameters p = parameters("stalled");
  p.sim.faults.ee_blocked_from = 2.5;
  p.control.commander.stall_time = 1.0;
  p.control.tracker.noise = 0.0;  // tracker noise alone moves the EE by more than 1 mm/s
  const PcrExecutorResult r = PcrExecutor(pcr(), p).run(short_line());
  print(r);
  EXPECT_EQ(r.reason, PcrStopReason::Commander);
  EXPECT_EQ(r.commander_termination, PcrTermination::Stalled);
  expect_complete_log(r);
}

TEST(PcrExecutor, CurrentSaturationStops) {
  PcrExecutorParameters p = parameters("saturation");
  // A current limit far below what the move to the reference's start asks for (as with a
  // jammed tendon): the motor loops sit at the limit.
  p.control.motor_control.current_limit = 0.2;
  p.saturation_time = 0.2;
  const PcrExecutorResult r = PcrExecutor(pcr(), p).run(short_line());
  print(r);
  EXPECT_EQ(r.reason, PcrStopReason::CurrentSaturation);
  EXPECT_NE(r.message.find("at the current limit 0.2 A"), std::string::npos) << r.message;
  EXPECT_EQ(r.final_state, "stopped");
  EXPECT_LT(r.rest_speed_at_disable, p.rest_speed);
  expect_complete_log(r);
}

TEST(PcrExecutor, MotorsAwayFromHomeAreRefused) {
  PcrExecutorParameters p = parameters("not_home");
  p.sim.initial_motor_angles = PcrArmVector::Zero(2);
  p.sim.initial_motor_angles[1] = 3.0;
  const PcrExecutorResult r = PcrExecutor(pcr(), p).run(short_line());
  print(r);
  EXPECT_EQ(r.reason, PcrStopReason::StartNotHome);
  EXPECT_NE(r.message.find("motor 1"), std::string::npos) << r.message;
  EXPECT_EQ(r.tracking_cycles, 0);
  EXPECT_DOUBLE_EQ(r.max_current, 0.0);
  expect_complete_log(r);
}

TEST(PcrBusBudget, OneBoardWarnsTwoRefuse) {
  const BusBudget one = pcr_bus_budget(1, 1000000, 1000.0);
  EXPECT_EQ(one.verdict, BusBudget::Verdict::Warn) << one.message;
  EXPECT_NEAR(one.frames_per_cycle_rx, 5.001, 1e-9);
  EXPECT_EQ(pcr_bus_budget(2, 1000000, 1000.0).verdict, BusBudget::Verdict::Refuse);
  EXPECT_EQ(pcr_bus_budget(1, 1000000, 500.0).verdict, BusBudget::Verdict::Ok);
}

}  // namespace
}  // namespace trajcal::can
