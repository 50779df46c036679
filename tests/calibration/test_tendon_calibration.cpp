// PCR tendon calibration (calibration/tendon_calibration.hpp) on logs the simulator
// (planners/pcr_sim.hpp) makes for a robot that really differs from the nominal pcr preset:
// tendon ratio x1.03 / x0.97, motor zero offsets +2 / -2 rad, a 1 mm tendon dead-band, bases
// shifted by a few mm, arm length +5 mm. The simulator runs the TRUE robot; the log's motor
// readings are scale * q + offset (planners/pcr_log_export.hpp), the tracker is sampled at 5 Hz
// with 0.5 mm noise per axis. The calibration starts from the nominal preset.
//
// Also the generator of examples/pcr_logs: with TRAJCAL_WRITE_PCR_EXAMPLE=DIR set,
// TendonExample.Regenerate writes the bundled example log there (otherwise it is skipped).
#include "calibration/tendon_calibration.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <memory>
#include <string>

#include "planners/pcr_log_export.hpp"
#include "planners/pcr_reference.hpp"
#include "planners/pcr_sim.hpp"
#include "problems/error.hpp"
#include "problems/robot.hpp"
#include "tests/support/temp_dir.hpp"

namespace trajcal {
namespace {

using test::error_message_of;
using test::TempDir;

constexpr double kNoise = 0.0005;  // tracker noise per axis [m]
// RMS of the 2-D noise |n|: the floor of any held-out EE RMSE.
const double kNoiseRms = std::sqrt(2.0) * kNoise;

PcrArmVector arms(double a, double b) {
  PcrArmVector v(2);
  v << a, b;
  return v;
}

struct Truth {
  PcrParameters robot;  // the simulated robot's geometry
  PcrArmVector ratio = arms(1.03, 0.97);
  PcrArmVector offset = arms(2.0, -2.0);
  double deadband = 0.001;  // [m]
  double friction = 0.0;    // [N]

  // The truth in the calibration's parameter order (tendon_calibration.cpp's layout).
  double value(const std::string& name) const {
    if (name == "base[0].x") return robot.bases[0].x();
    if (name == "base[0].y") return robot.bases[0].y();
    if (name == "base[1].x") return robot.bases[1].x();
    if (name == "base[1].y") return robot.bases[1].y();
    if (name == "arm_length") return robot.arm_length;
    if (name == "ratio[0]") return ratio[0];
    if (name == "ratio[1]") return ratio[1];
    if (name == "zero_offset[0]") return offset[0];
    if (name == "zero_offset[1]") return offset[1];
    if (name == "deadband") return deadband;
    if (name == "friction") return friction;
    ADD_FAILURE() << "no truth for " << name;
    return 0.0;
  }
};

Truth make_truth(double friction) {
  Truth t;
  t.robot = load_pcr("pcr");
  t.robot.arm_length += 0.005;
  t.robot.bases[0] += Eigen::Vector2d(0.003, -0.002);
  t.robot.bases[1] += Eigen::Vector2d(-0.002, 0.004);
  t.friction = friction;
  return t;
}

// Two runs of the thesis's prismatic PID controller on the TRUE robot: the zig-zag with the
// arms bulging outward, the circle with both bend sides flipped (so each arm bends both ways:
// zero offset and dead-band become separable).
std::vector<PcrTrackResult> simulate(const Truth& truth) {
  const PcrModel model(truth.robot);
  std::vector<PcrTrackResult> runs;
  struct Run {
    PcrReferenceKind reference;
    double sign0, sign1;
  };
  for (const Run& r :
       {Run{PcrReferenceKind::Zigzag, -1, 1}, Run{PcrReferenceKind::Circle, 1, -1}}) {
    PcrSimParameters p;
    p.controller = PcrControllerKind::PrismaticPid;
    p.pid.bend_signs = arms(r.sign0, r.sign1);
    p.plant.friction_force = truth.friction;
    p.plant.tendon_deadband = truth.deadband;
    runs.push_back(run_pcr_reference(model, make_pcr_reference(r.reference), p));
    EXPECT_TRUE(runs.back().ok) << runs.back().message;
  }
  return runs;
}

PcrLogExportOptions export_options(const Truth& truth) {
  PcrLogExportOptions o;
  o.tracker_noise = kNoise;
  o.motor_scale = truth.ratio;
  o.motor_offset = truth.offset;
  o.seed = 7;
  return o;
}

// Logs made once per test binary: without friction (the CC model is exact) and with the
// simulator's default table friction 0.05 N (only the rod model is).
struct Dataset {
  Truth truth;
  std::vector<PcrTrackResult> runs;
  PcrLog log;
};
const Dataset& dataset(bool friction) {
  static std::unique_ptr<Dataset> cached[2];
  std::unique_ptr<Dataset>& d = cached[friction ? 1 : 0];
  if (!d) {
    d = std::make_unique<Dataset>();
    d->truth = make_truth(friction ? 0.05 : 0.0);
    d->runs = simulate(d->truth);
    d->log = pcr_log_from_runs(d->runs, export_options(d->truth));
  }
  return *d;
}

// Every fitted parameter within 3 sigma of the truth, and sigma small enough to mean it.
void expect_truth_within_3_sigma(const TendonCalibrationResult& r, const Truth& truth) {
  for (const TendonCalibrationParameter& p : r.parameters) {
    SCOPED_TRACE(p.name);
    ASSERT_TRUE(p.fitted);
    EXPECT_GT(p.sigma, 0.0);
    EXPECT_LE(std::abs(p.value - truth.value(p.name)), 3.0 * p.sigma)
        << "fitted " << p.value << " +- " << p.sigma << ", truth " << truth.value(p.name);
    const double bound = p.unit == "m"     ? (p.name == "deadband" ? 3e-4 : 3e-3)
                         : p.unit == "rad" ? 0.1
                         : p.unit == "N"   ? 5e-3
                                           : 5e-3;  // ratio
    EXPECT_LT(p.sigma, bound);
  }
}

TEST(TendonCalibration, CcFitRecoversTheTruthFromAFrictionlessLog) {
  const Dataset& d = dataset(false);
  const TendonCalibrationResult r = calibrate_tendons(load_pcr("pcr"), d.log);
  ASSERT_TRUE(r.ok()) << r.message;
  EXPECT_FALSE(r.replayed);
  EXPECT_GT(r.fit_samples, 90);
  EXPECT_GT(r.holdout_samples, 35);
  expect_truth_within_3_sigma(r, d.truth);
  // Before: the nominal robot is off by centimetres; after: at the tracker noise.
  EXPECT_GT(r.holdout_before.rmse, 0.015);
  EXPECT_LT(r.holdout_after.rmse, 1.3 * kNoiseRms);
  EXPECT_GT(r.holdout_after.rmse, 0.7 * kNoiseRms);
  EXPECT_GT(r.holdout_before.rmse, 20.0 * r.holdout_after.rmse);
  EXPECT_NEAR(r.residual_sigma, kNoise, 0.25 * kNoise);
  EXPECT_EQ(r.outliers, 0);
  EXPECT_TRUE(r.dropped.empty());
  for (const std::string& w : r.warnings)
    EXPECT_EQ(w.find("signature of friction"), std::string::npos) << w;
  EXPECT_GT(r.fit_time_s, 0.0);
  EXPECT_GE(r.total_time_s, r.fit_time_s);
  // The fitted robot is a valid robot whose motor model reproduces the truth's.
  EXPECT_NO_THROW(PcrModel{r.robot});
  EXPECT_EQ(r.covariance.rows(), 10);
  EXPECT_NEAR(r.correlation(0, 0), 1.0, 1e-12);
}

TEST(TendonCalibration, RodReplayRecoversTheTruthAndTheTableFriction) {
  const Dataset& d = dataset(true);
  TendonCalibrationOptions options;
  options.model = PcrEeModel::Rod;
  const TendonCalibrationResult r = calibrate_tendons(load_pcr("pcr"), d.log, options);
  ASSERT_TRUE(r.ok()) << r.message;
  EXPECT_TRUE(r.replayed);
  EXPECT_GT(r.replay_steps, 1400);
  expect_truth_within_3_sigma(r, d.truth);
  EXPECT_LT(r.holdout_after.rmse, 1.3 * kNoiseRms);
  EXPECT_GT(r.holdout_before.rmse, 20.0 * r.holdout_after.rmse);
  std::printf("rod replay: %d iterations, %.2f s, %ld rod solves; held-out RMSE %.3f -> %.3f mm\n",
              r.iterations, r.fit_time_s, r.model_evaluations, r.holdout_before.rmse * 1e3,
              r.holdout_after.rmse * 1e3);

  // The CC model cannot explain the friction: its error stays several times the noise.
  const TendonCalibrationResult cc = calibrate_tendons(load_pcr("pcr"), d.log);
  EXPECT_GT(cc.holdout_after.rmse, 4.0 * r.holdout_after.rmse);
  bool friction_hint = false;
  for (const std::string& w : cc.warnings)
    friction_hint = friction_hint || w.find("signature of friction") != std::string::npos;
  EXPECT_TRUE(friction_hint);
  // Per-sample rod solves (friction from the estimated EE velocity) miss the friction's
  // memory: better than CC, worse than the replay.
  options.replay_rate = 0.0;
  const TendonCalibrationResult static_rod = calibrate_tendons(load_pcr("pcr"), d.log, options);
  EXPECT_FALSE(static_rod.replayed);
  EXPECT_LT(static_rod.holdout_after.rmse, cc.holdout_after.rmse);
  EXPECT_GT(static_rod.holdout_after.rmse, r.holdout_after.rmse);
}

TEST(TendonCalibration, WithoutFrictionTheRodModelIsTheCcModel) {
  const Dataset& d = dataset(false);
  const PcrAlignment a = align_pcr_log(d.log);
  TendonParameters t = TendonParameters::nominal(2);
  t.ratio = d.truth.ratio;
  t.zero_offset = d.truth.offset;
  t.deadband.setConstant(d.truth.deadband);
  std::vector<Eigen::Vector2d> cc, rod;
  EXPECT_EQ(predict_pcr_ee(PcrEeModel::Cc, d.truth.robot, t, a.samples, &cc), 0);
  EXPECT_EQ(predict_pcr_ee(PcrEeModel::Rod, d.truth.robot, t, a.samples, &rod), 0);
  double worst = 0.0;
  for (size_t k = 0; k < cc.size(); ++k) worst = std::max(worst, (cc[k] - rod[k]).norm());
  EXPECT_LT(worst, 1e-6);
  // At the truth the CC error is the tracker noise alone.
  const PcrEeErrorStats e = pcr_ee_errors(PcrEeModel::Cc, d.truth.robot, t, a.samples);
  EXPECT_NEAR(e.rmse, kNoiseRms, 0.2 * kNoiseRms);
  // The motor model: past the band, q - o = ratio * k * kappa.
  PcrArmVector q = arms(150.0, -40.0);
  const PcrArmVector kappa = tendon_curvatures(d.truth.robot, t, q);
  const double k = d.truth.robot.motor_angle_per_curvature();
  const double half_band = 0.5 * t.deadband[0] * d.truth.robot.gear_ratio /
                           d.truth.robot.spindle_radius;  // [rad] of motor angle, nominal ratio
  EXPECT_NEAR(kappa[0], (150.0 - 2.0 - half_band * 1.03) / (1.03 * k), 1e-12);
  EXPECT_NEAR(kappa[1], (-40.0 + 2.0 + half_band * 0.97) / (0.97 * k), 1e-12);
  q = arms(2.5, -2.5);  // inside the band: straight
  EXPECT_EQ(tendon_curvatures(d.truth.robot, t, q), PcrArmVector::Zero(2));
}

TEST(TendonCalibration, OneSidedBendingDropsTheDeadBandAndWarns) {
  const Dataset& d = dataset(false);
  // Only the first run (zig-zag, arms bulging outward): arm 0 never bends the other way.
  PcrLogExportOptions o = export_options(d.truth);
  const PcrLog one = pcr_log_from_runs({d.runs[0]}, o);
  const TendonCalibrationResult r = calibrate_tendons(load_pcr("pcr"), one);
  ASSERT_NE(r.status, TendonCalibrationStatus::Failed) << r.message;
  bool warned = false;
  for (const std::string& w : r.warnings)
    warned = warned || w.find("one side only") != std::string::npos;
  EXPECT_TRUE(warned);
  ASSERT_FALSE(r.dropped.empty());
  EXPECT_NE(r.dropped[0].find("deadband"), std::string::npos) << r.dropped[0];
  const TendonCalibrationParameter* band = r.find("deadband");
  ASSERT_NE(band, nullptr);
  EXPECT_FALSE(band->fitted);
  EXPECT_EQ(band->value, 0.0);
  // The remaining parameters still explain the data: the offsets absorb the band.
  EXPECT_LT(r.holdout_after.rmse, 1.3 * kNoiseRms);
}

TEST(TendonCalibration, MasksFixedNamesAndPerArmDeadBand) {
  const Dataset& d = dataset(false);
  const PcrParameters nominal = load_pcr("pcr");
  TendonCalibrationOptions options;
  options.fixed = {"base[0]", "arm_length"};
  const TendonCalibrationResult r = calibrate_tendons(nominal, d.log, options);
  ASSERT_TRUE(r.ok()) << r.message;
  for (const char* name : {"base[0].x", "base[0].y", "arm_length"}) {
    SCOPED_TRACE(name);
    EXPECT_FALSE(r.find(name)->fitted);
    EXPECT_EQ(r.find(name)->sigma, 0.0);
  }
  EXPECT_EQ(r.robot.bases[0], nominal.bases[0]);
  EXPECT_EQ(r.robot.arm_length, nominal.arm_length);
  EXPECT_TRUE(r.find("base[1].x")->fitted);
  EXPECT_EQ(r.fitted_names.size(), 7u);
  // Wrong geometry held fixed: the fit cannot reach the noise.
  EXPECT_GT(r.holdout_after.rmse, 1.4 * kNoiseRms);

  options.fixed = {"base[2]"};
  const std::string msg = error_message_of([&] { calibrate_tendons(nominal, d.log, options); });
  EXPECT_NE(msg.find("unknown parameter 'base[2]'"), std::string::npos) << msg;

  options.fixed.clear();
  options.fit_bases = false;
  options.fit_ratio = false;
  const TendonCalibrationResult masked = calibrate_tendons(nominal, d.log, options);
  EXPECT_FALSE(masked.find("ratio[1]")->fitted);
  EXPECT_EQ(masked.tendons.ratio, arms(1.0, 1.0));

  TendonCalibrationOptions per_arm;
  per_arm.per_arm_deadband = true;
  const TendonCalibrationResult pa = calibrate_tendons(nominal, d.log, per_arm);
  ASSERT_TRUE(pa.ok()) << pa.message;
  for (const char* name : {"deadband[0]", "deadband[1]"}) {
    SCOPED_TRACE(name);
    const TendonCalibrationParameter* p = pa.find(name);
    ASSERT_NE(p, nullptr);
    EXPECT_LE(std::abs(p->value - d.truth.deadband), 3.0 * p->sigma);
  }
}

TEST(TendonCalibration, RobustLossResistsTrackerOutliers) {
  const Dataset& d = dataset(false);
  PcrLog log = d.log;
  // Every 12th tracker sample 3 cm off (a reflection): ~8 % outliers.
  int corrupted = 0;
  for (size_t k = 5; k < log.tracker.samples.size(); k += 12, ++corrupted)
    log.tracker.samples[k].p += Eigen::Vector2d(0.03, -0.01);
  TendonCalibrationOptions options;
  options.holdout = 0.0;  // every outlier lands in the fit
  const TendonCalibrationResult huber = calibrate_tendons(load_pcr("pcr"), log, options);
  ASSERT_TRUE(huber.ok()) << huber.message;
  EXPECT_EQ(huber.outliers, corrupted);
  options.loss = TendonCalibrationOptions::Loss::None;
  const TendonCalibrationResult plain = calibrate_tendons(load_pcr("pcr"), log, options);
  // Against the clean log's truth, the robust fit stays far closer.
  const PcrAlignment clean = align_pcr_log(d.log);
  const double e_huber =
      pcr_ee_errors(PcrEeModel::Cc, huber.robot, huber.tendons, clean.samples).rmse;
  const double e_plain =
      pcr_ee_errors(PcrEeModel::Cc, plain.robot, plain.tendons, clean.samples).rmse;
  EXPECT_LT(e_huber, 1.3 * kNoiseRms);
  EXPECT_GT(e_plain, 2.0 * e_huber);
}

TEST(TendonCalibration, CorrelationWarningsNameThePairs) {
  const Dataset& d = dataset(false);
  TendonCalibrationOptions options;
  options.correlation_warning = 0.9;
  const TendonCalibrationResult r = calibrate_tendons(load_pcr("pcr"), d.log, options);
  int expected = 0;
  for (Eigen::Index a = 0; a < r.correlation.rows(); ++a)
    for (Eigen::Index b = a + 1; b < r.correlation.cols(); ++b)
      expected += std::abs(r.correlation(a, b)) > 0.9;
  int found = 0;
  bool gauge_hint = false;
  for (const std::string& w : r.warnings) {
    found += w.find("strongly correlated") != std::string::npos;
    gauge_hint = gauge_hint || w.find("common shift of the bases") != std::string::npos;
  }
  EXPECT_GT(expected, 0);
  EXPECT_EQ(found, expected);
  // The bases' y coordinates move the workspace together (tracker registration).
  EXPECT_GT(std::abs(r.correlation(1, 3)), 0.9);
  EXPECT_TRUE(gauge_hint);
  EXPECT_GT(r.condition_number, 1.0);
}

TEST(TendonCalibration, CalibratedRobotFileLoadsBack) {
  const Dataset& d = dataset(false);
  const TendonCalibrationResult r = calibrate_tendons(load_pcr("pcr"), d.log);
  TempDir dir;
  const std::string path = (dir.path() / "robot.yaml").string();
  write_calibrated_pcr_yaml(r, path, "pcr-test");
  EXPECT_FALSE(std::filesystem::exists(path + ".tmp"));
  const PcrParameters back = load_pcr(path);
  EXPECT_EQ(back.name, "pcr-test");
  EXPECT_NEAR(back.arm_length, r.robot.arm_length, 1e-8);
  for (int i = 0; i < 2; ++i) EXPECT_NEAR((back.bases[i] - r.robot.bases[i]).norm(), 0.0, 1e-8);
  EXPECT_NEAR(back.tendon_offset, 0.011, 1e-12);
  EXPECT_EQ(back.gear_ratio, 64.0);
  // The per-arm map comes back as the robot's tendon calibration: PcrModel's curvature of a
  // reading is the calibration's own (in and out of the slack band), and motor_angle inverts it.
  ASSERT_EQ(back.tendon_calibration.ratio.size(), 2u);
  const PcrModel model(back);
  for (double q : {-150.0, -40.0, -0.01, 0.0, 0.02, 35.0, 140.0}) {
    const PcrArmVector readings = PcrArmVector::Constant(2, q);
    const PcrArmVector expected = tendon_curvatures(r.robot, r.tendons, readings);
    for (int i = 0; i < 2; ++i) {
      SCOPED_TRACE("arm " + std::to_string(i) + ", q " + std::to_string(q));
      EXPECT_NEAR(model.curvature(i, q), expected[i], 1e-7 * (1.0 + std::abs(expected[i])));
      if (expected[i] != 0.0) {
        EXPECT_NEAR(model.motor_angle(i, model.curvature(i, q)), q, 1e-9 * (1.0 + std::abs(q)));
      }
    }
  }
  // So forward kinematics from the logged readings reproduces the fitted predictions.
  std::vector<Eigen::Vector2d> predicted;
  const PcrAlignment aligned = align_pcr_log(d.log);
  predict_pcr_ee(PcrEeModel::Cc, r.robot, r.tendons, aligned.samples, &predicted);
  int compared = 0;
  for (size_t k = 0; k < aligned.samples.size() && compared < 20; ++k) {
    Eigen::Vector2d ee;
    if (!predicted[k].allFinite() ||
        model.forward_from_motor(aligned.samples[k].q, &ee) != PcrFkStatus::Ok)
      continue;
    EXPECT_LT((ee - predicted[k]).norm(), 1e-6);
    ++compared;
  }
  EXPECT_EQ(compared, 20);
  EXPECT_EQ(back.beam.material, r.robot.beam.material);
  const nlohmann::json j = tendon_calibration_report(r);
  EXPECT_EQ(j["status"], "converged");
  EXPECT_EQ(j["parameters"].size(), r.parameters.size());
  EXPECT_EQ(j["errors"]["holdout_after"]["rmse_m"].get<double>(), r.holdout_after.rmse);
  EXPECT_EQ(j["arms"][1]["ratio"].get<double>(), r.tendons.ratio[1]);
}

TEST(TendonCalibration, BadInputsAndTooLittleData) {
  const Dataset& d = dataset(false);
  const PcrParameters nominal = load_pcr("pcr");
  PcrAlignment a = align_pcr_log(d.log);
  a.samples.resize(4);  // 8 residuals for 10 parameters
  const TendonCalibrationResult few = calibrate_tendons(nominal, a.samples);
  EXPECT_EQ(few.status, TendonCalibrationStatus::Failed);
  EXPECT_NE(few.message.find("not enough data"), std::string::npos) << few.message;
  TendonCalibrationOptions bad;
  bad.holdout = 1.0;
  EXPECT_NE(error_message_of([&] { calibrate_tendons(nominal, a.samples, bad); }).find("holdout"),
            std::string::npos);
  PcrLog three = d.log;
  three.motors.num_motors = 3;
  EXPECT_NE(error_message_of([&] { calibrate_tendons(nominal, three); }).find("3 motors"),
            std::string::npos);
  TendonParameters t = TendonParameters::nominal(2);
  t.ratio[0] = -1.0;
  EXPECT_NE(error_message_of([&] { calibrate_tendons(nominal, a.samples, {}, &t); }).find("ratio"),
            std::string::npos);
  EXPECT_EQ(parse_pcr_ee_model("rod"), PcrEeModel::Rod);
  EXPECT_NE(error_message_of([] { parse_pcr_ee_model("spline"); }).find("expected cc or rod"),
            std::string::npos);
}

TEST(TendonCalibration, LogExportAppliesTheReadingTransformAndDropouts) {
  const Dataset& d = dataset(false);
  PcrLogExportOptions o = export_options(d.truth);
  o.dropout_probability = 0.1;
  o.include_setpoints = false;
  const PcrLog log = pcr_log_from_runs(d.runs, o);
  EXPECT_FALSE(log.motors.has_setpoints);
  ASSERT_EQ(log.motors.samples.size(), d.runs[0].log.size() + d.runs[1].log.size());
  const PcrSimSample& s = d.runs[0].log[250];
  const PcrMotorSample& m = log.motors.samples[250];
  EXPECT_NEAR(m.q[0], 1.03 * s.motor_angle[0] + 2.0, 1e-12);
  EXPECT_NEAR(m.qdot[1], 0.97 * s.motor_velocity[1], 1e-12);
  // Run 2 starts run_gap after run 1 on the log's clock.
  const PcrMotorSample& first2 = log.motors.samples[d.runs[0].log.size()];
  EXPECT_NEAR(first2.t - log.motors.samples[d.runs[0].log.size() - 1].t, o.run_gap, 1e-12);
  int invalid = 0;
  for (const PcrTrackerSample& t : log.tracker.samples) invalid += !t.valid;
  EXPECT_GT(invalid, 0);
  EXPECT_LT(invalid, static_cast<int>(log.tracker.samples.size()) / 4);
  // Tracker at 5 Hz, never on the 100 Hz motor grid (phase 13 ms).
  EXPECT_NEAR(log.tracker.samples[1].t - log.tracker.samples[0].t, 0.2, 1e-12);
  EXPECT_NEAR(log.tracker.samples[0].t, 0.013, 1e-12);
  const PcrAlignment a = align_pcr_log(log);
  EXPECT_EQ(a.invalid, invalid);
  EXPECT_EQ(a.in_gaps + a.outside, 0);
  EXPECT_NE(error_message_of([&] { pcr_log_from_runs({}, o); }).find("no runs"), std::string::npos);
}

// The generator of examples/pcr_logs (see its README.md).
TEST(TendonExample, Regenerate) {
  const char* out = std::getenv("TRAJCAL_WRITE_PCR_EXAMPLE");
  if (!out || !*out) GTEST_SKIP() << "set TRAJCAL_WRITE_PCR_EXAMPLE=DIR to write the example";
  const Dataset& d = dataset(true);
  PcrLogExportOptions o = export_options(d.truth);
  o.dropout_probability = 0.02;
  o.include_setpoints = false;  // keeps the example small
  export_pcr_log(d.runs, out, o);
  const PcrLog back = read_pcr_log(out);
  std::printf("wrote %s: %zu motor samples, %zu tracker samples\n", out, back.motors.samples.size(),
              back.tracker.samples.size());
}

}  // namespace
}  // namespace trajcal
