// Closed-loop PCR simulation (planners/pcr_sim): the thesis's controllers and ours against the
// rod-model robot. Short references keep the suite fast; the full table is `make bench`.
#include "planners/pcr_sim.hpp"

#include <gtest/gtest.h>

#include <cstdio>
#include <fstream>
#include <string>

#include "problems/error.hpp"
#include "problems/robot.hpp"
#include "tests/support/temp_dir.hpp"

namespace trajcal {
namespace {

PcrReference short_line() {
  // The thesis's horizontal line at double speed (5 s) keeps the test short.
  PcrReference ref = make_pcr_reference(PcrReferenceKind::HorizontalLine);
  ref.waypoint_period = 0.1;
  return ref;
}

PcrSimParameters quick(PcrControllerKind controller) {
  PcrSimParameters p;
  p.controller = controller;
  p.commander.hold_period = 0.2;
  return p;
}

TEST(PcrSim, ModelBasedControllerTracksWithinFiveMillimetresWithFriction) {
  const PcrModel model(load_pcr("pcr"));
  const PcrSimParameters p = quick(PcrControllerKind::ModelBased);
  ASSERT_GT(p.plant.friction_force, 0.0);  // the default plant has table friction
  const PcrTrackResult r = run_pcr_reference(model, short_line(), p);
  ASSERT_TRUE(r.ok) << r.message;
  EXPECT_LE(r.rmse, 0.005);
  EXPECT_NEAR(r.duration, short_line().duration(), 0.02);
  EXPECT_NEAR(r.path_length, 0.300, 0.03);
  EXPECT_EQ(r.plant_failures, 0);
  EXPECT_GT(r.controller_update_us, 0.0);
}

TEST(PcrSim, ModelBasedControllerIsNearlyExactWithoutFrictionAndNoise) {
  const PcrModel model(load_pcr("pcr"));
  PcrSimParameters p = quick(PcrControllerKind::ModelBased);
  p.plant.friction_force = 0.0;
  p.tracker.noise = 0.0;
  const PcrTrackResult r = run_pcr_reference(model, short_line(), p);
  ASSERT_TRUE(r.ok) << r.message;
  EXPECT_LE(r.rmse, 0.002);
}

TEST(PcrSim, ThesisControllersCompleteTheReferenceWithTheirTypicalLag) {
  const PcrModel model(load_pcr("pcr"));
  for (PcrControllerKind c : {PcrControllerKind::DifferentialCc, PcrControllerKind::PrismaticPid}) {
    SCOPED_TRACE(to_string(c));
    const PcrTrackResult r = run_pcr_reference(model, short_line(), quick(c));
    ASSERT_TRUE(r.ok) << r.message;
    // The thesis measured 43-150 mm RMSE on hardware; these P-type laws lag a moving goal.
    EXPECT_GT(r.rmse, 0.005);
    EXPECT_LT(r.rmse, 0.15);
    EXPECT_LT(r.controller_update_us, 1000.0);  // sanity of the timing bookkeeping, not speed
    // The commander went READY -> REFERENCE_STARTING -> HOLDING -> REFERENCE_TRACKING -> READY.
    std::vector<PcrCommanderState> states;
    for (const PcrTransition& t : r.transitions) states.push_back(t.to);
    const std::vector<PcrCommanderState> expected = {
        PcrCommanderState::ReferenceStarting, PcrCommanderState::Holding,
        PcrCommanderState::ReferenceTracking, PcrCommanderState::Ready};
    EXPECT_EQ(states, expected);
    EXPECT_EQ(r.transitions.back().cause, PcrTermination::TrackingFinished);
  }
}

TEST(PcrSim, RunsAreDeterministicForASeed) {
  const PcrModel model(load_pcr("pcr"));
  const PcrSimParameters p = quick(PcrControllerKind::PrismaticPid);
  const PcrTrackResult a = run_pcr_reference(model, short_line(), p);
  const PcrTrackResult b = run_pcr_reference(model, short_line(), p);
  ASSERT_TRUE(a.ok && b.ok);
  EXPECT_DOUBLE_EQ(a.rmse, b.rmse);
  ASSERT_EQ(a.log.size(), b.log.size());
  EXPECT_EQ(a.log.back().ee, b.log.back().ee);
}

TEST(PcrSim, RepetitionTaskScoresTheSpreadOfRepeatedRuns) {
  const PcrModel model(load_pcr("pcr"));
  PcrRepetitionTask task;
  task.repetitions = 3;
  for (PcrControllerKind c : {PcrControllerKind::PrismaticPid, PcrControllerKind::ModelBased}) {
    SCOPED_TRACE(to_string(c));
    const PcrTrackResult r = run_pcr_repetition(model, task, quick(c));
    ASSERT_TRUE(r.ok) << r.message;
    EXPECT_EQ(r.repetitions_succeeded, 3);
    ASSERT_EQ(r.repetition_times.size(), 3u);
    for (double t : r.repetition_times) EXPECT_GT(t, 0.1);
    // Same start, same goal, only tracker noise differs: the paths nearly coincide.
    EXPECT_GE(r.max_frechet, 0.0);
    EXPECT_LT(r.max_frechet, 0.02);
  }
}

TEST(PcrSim, UnreachableWaypointsAreReportedNotClipped) {
  const PcrModel model(load_pcr("pcr"));
  PcrReference ref = short_line();
  ref.name = "too-far";
  ref.waypoints[7] = Eigen::Vector2d(0.25, 0.75);  // 0.93 m from both bases (l = 0.80 m)
  try {
    run_pcr_reference(model, ref, quick(PcrControllerKind::PrismaticPid));
    FAIL() << "expected an error";
  } catch (const Error& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("waypoint 7"), std::string::npos) << m;
    EXPECT_NE(m.find("beyond the arm length"), std::string::npos) << m;
  }
  ref.waypoints[7] = model.base(1) + Eigen::Vector2d(0.0, 0.01);  // 1 cm above a base
  try {
    check_pcr_reference_reachable(model, ref);
    FAIL() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("exclusion radius"), std::string::npos) << e.what();
  }
}

TEST(PcrSim, LostTrackerEndsTheRunWithItsTerminationCause) {
  const PcrModel model(load_pcr("pcr"));
  PcrSimParameters p = quick(PcrControllerKind::PrismaticPid);
  p.tracker.dropout_probability = 1.0;
  const PcrTrackResult r = run_pcr_reference(model, short_line(), p);
  EXPECT_FALSE(r.ok);
  EXPECT_NE(r.message.find(to_string(PcrTermination::TrackerLost)), std::string::npos) << r.message;
}

TEST(PcrSim, ModelBasedControllerCompletesWithATendonDeadBand) {
  const PcrModel model(load_pcr("pcr"));
  PcrSimParameters p = quick(PcrControllerKind::ModelBased);
  p.plant.friction_force = 0.0;
  p.tracker.noise = 0.0;
  const PcrTrackResult clean = run_pcr_reference(model, short_line(), p);
  p.plant.tendon_deadband = 0.002;  // 2 mm of slack
  const PcrTrackResult slack = run_pcr_reference(model, short_line(), p);
  ASSERT_TRUE(clean.ok && slack.ok) << slack.message;
  // The arms never pass through straight on this line, so the tendons stay on one side: the
  // model-based controller's integral absorbs the offset; the run still completes accurately.
  EXPECT_LE(slack.rmse, 0.005);
}

TEST(PcrSim, CsvLogHasAHeaderWithUnitsAndOneRowPerSample) {
  const PcrModel model(load_pcr("pcr"));
  const PcrTrackResult r =
      run_pcr_reference(model, short_line(), quick(PcrControllerKind::PrismaticPid));
  test::TempDir dir("pcr_sim_log");
  const std::string path = (dir.path() / "run.csv").string();
  write_pcr_log_csv(r, path);
  std::ifstream in(path);
  std::string header, line;
  std::getline(in, header);
  EXPECT_EQ(header.rfind("t_s,state,motor_mode,goal_x_m", 0), 0u) << header;
  EXPECT_NE(header.find("tension1_N"), std::string::npos);
  size_t rows = 0;
  while (std::getline(in, line)) ++rows;
  EXPECT_EQ(rows, r.log.size());
  EXPECT_FALSE(std::ifstream(path + ".tmp").good());
  EXPECT_THROW(write_pcr_log_csv(r, (dir.path() / "missing" / "dir" / "run.csv").string()), Error);
}

TEST(PcrSim, ControllerNamesAndBadParameters) {
  EXPECT_EQ(parse_pcr_controller("cc"), PcrControllerKind::DifferentialCc);
  EXPECT_EQ(parse_pcr_controller("pid"), PcrControllerKind::PrismaticPid);
  EXPECT_EQ(parse_pcr_controller("model"), PcrControllerKind::ModelBased);
  EXPECT_THROW(parse_pcr_controller("mpc"), Error);
  const PcrModel model(load_pcr("pcr"));
  PcrSimParameters p = quick(PcrControllerKind::PrismaticPid);
  p.control_period = 0.0;
  EXPECT_THROW(run_pcr_reference(model, short_line(), p), Error);
  p = quick(PcrControllerKind::PrismaticPid);
  p.plant.friction_force = -1.0;
  EXPECT_THROW(run_pcr_reference(model, short_line(), p), Error);
}

}  // namespace
}  // namespace trajcal
