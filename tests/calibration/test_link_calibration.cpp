// Link calibration on simulated data: models reproduce the chains, analytic-vs-numeric
// Jacobians, recovery of perturbed seed-arm / medarm / parallel-axis chains (held-out RMSE
// within 1.5x the noise, identified parameters within 3 sigma of the truth), the robust loss,
// masks, the exported robot files, and the bundled example data.
#include "calibration/link_calibration.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "problems/error.hpp"
#include "tests/support/temp_dir.hpp"
#include "tests/support/test_support.hpp"

namespace fs = std::filesystem;

namespace trajcal {
namespace {

using test::error_message_of;
using test::TempDir;

constexpr double kDeg = M_PI / 180.0;

Eigen::Isometry3d tracker_base() {
  // A tracker about 2 m from the robot, turned and tilted.
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = (Eigen::AngleAxisd(30 * kDeg, Eigen::Vector3d::UnitZ()) *
                Eigen::AngleAxisd(2 * kDeg, Eigen::Vector3d::UnitX()))
                   .toRotationMatrix();
  T.translation() << 1.8, -0.6, -0.4;
  return T;
}

std::vector<Eigen::Vector3d> two_markers() {
  return {Eigen::Vector3d(0.02, 0.0, 0.08), Eigen::Vector3d(-0.03, 0.025, 0.06)};
}

// The true model: tracker base, markers, and joint errors on `columns` (default: all).
struct Truth {
  ArmCalibrationModel model;  // base reference = the true base
  Eigen::VectorXd x;
};

Truth make_truth(const ArmCalibrationModel& nominal, std::uint64_t seed,
                 const std::vector<int>& columns = {}) {
  Truth t{nominal, nominal.nominal_parameters()};
  t.model.set_base_reference(tracker_base());
  PerturbationOptions p;
  p.seed = seed;
  t.x = perturb_parameters(nominal, t.x, p, columns);
  return t;
}

// The identifiable parameters of `model` over `poses` (at nominal, markers known).
std::vector<int> identifiable(const ArmCalibrationModel& model,
                              const std::vector<Eigen::VectorXd>& poses) {
  return arm_identifiability(model, model.nominal_parameters(), poses).analysis.identifiable;
}

std::vector<int> joint_columns(const ArmCalibrationModel& model, const std::vector<int>& among) {
  std::vector<int> out;
  for (int c : among)
    if (model.parameters()[c].group == ParameterGroup::Joint) out.push_back(c);
  return out;
}

// Truth of the base parameters relative to the fitted base reference.
Eigen::Matrix<double, 6, 1> base_truth(const LinkCalibrationResult& r) {
  const Eigen::Isometry3d D = r.model.base_reference().inverse() * tracker_base();
  const Eigen::AngleAxisd aa(D.linear());
  Eigen::Matrix<double, 6, 1> out;
  out << D.translation(), aa.angle() * aa.axis();
  return out;
}

struct Scores {
  double max_abs_z = 0.0, mean_z2 = 0.0;
  int count = 0;
  std::string worst;
};

// |estimate - truth| / sigma over the identified parameters.
Scores score(const LinkCalibrationResult& r, const Eigen::VectorXd& x_true) {
  Scores s;
  const Eigen::Matrix<double, 6, 1> base = base_truth(r);
  for (const ParameterEstimate& e : r.parameters) {
    if (e.status != ParameterStatus::Identified) continue;
    const int i = r.model.find_parameter(e.parameter.name);
    const double truth = e.parameter.group == ParameterGroup::Base ? base[i] : x_true[i];
    const double z = (e.value - truth) / e.stddev;
    s.mean_z2 += z * z;
    ++s.count;
    if (std::fabs(z) > s.max_abs_z) {
      s.max_abs_z = std::fabs(z);
      s.worst = e.parameter.name;
    }
  }
  if (s.count > 0) s.mean_z2 /= s.count;
  return s;
}

const Robot& seed_arm() {
  static const Robot r = load_robot("seed-arm");
  return r;
}
const Robot& medarm() {
  static const Robot r = load_robot("medarm");
  return r;
}

ArmModelOptions model_options(LinkModel model, int markers = 2) {
  ArmModelOptions o;
  o.model = model;
  o.num_markers = markers;
  if (markers == 2) o.marker_guess = two_markers();
  if (markers == 1) o.marker_guess = {two_markers()[0]};
  return o;
}

// ------------------------------------------------------------------------------------------

TEST(LinkModel, ReproducesTheChainsInEveryParameterisation) {
  for (LinkModel kind : {LinkModel::Dh, LinkModel::Mdh, LinkModel::Urdf}) {
    SCOPED_TRACE(to_string(kind));
    const ArmCalibrationModel seed(seed_arm(), "arm", model_options(kind));
    EXPECT_EQ(seed.dof(), 7);
    EXPECT_EQ(seed.from_dh_table(), kind == LinkModel::Dh);
    const ArmCalibrationModel med(medarm(), "left_arm", model_options(kind));
    EXPECT_EQ(med.dof(), 8);
    EXPECT_FALSE(med.from_dh_table());
    const ArmCalibrationModel sub(medarm(), "left_mount:left_wrist", model_options(kind, 1));
    EXPECT_EQ(sub.dof(), 7);
    // The constructor checks FK on random poses; check once more against the chain here.
    for (const ArmCalibrationModel* m : {&seed, &med, &sub})
      for (const Eigen::VectorXd& q : m->random_poses(5, 3)) {
        const Eigen::Isometry3d a = m->tip_pose(Eigen::VectorXd::Zero(m->num_parameters()), q);
        EXPECT_LT(test::position_error(a, m->chain().tip_pose(q)), 1e-10);
        EXPECT_LT(test::rotation_error(a, m->chain().tip_pose(q)), 1e-10);
      }
  }
  const ArmCalibrationModel dh(seed_arm(), "arm", model_options(LinkModel::Dh));
  EXPECT_EQ(dh.num_parameters(), 6 + 6 + 7 * 4);
  EXPECT_GE(dh.find_parameter("joint7.beta"), 0);  // alpha7 = 0: frame 7 z parallel to z6
  EXPECT_EQ(dh.find_parameter("joint7.d"), -1);
  EXPECT_GE(dh.find_parameter("joint3.d"), 0);
  EXPECT_NEAR(dh.parameters()[dh.find_parameter("joint3.d")].nominal, 0.4, 1e-15);
  const ArmCalibrationModel urdf(medarm(), "left_arm", model_options(LinkModel::Urdf));
  EXPECT_EQ(urdf.num_parameters(), 6 + 6 + 8 * 6);
  // torso_yaw and left_joint1 are both vertical: the derived DH row between them is Hayati's.
  const ArmCalibrationModel med_dh(medarm(), "left_arm", model_options(LinkModel::Dh));
  EXPECT_GE(med_dh.find_parameter("torso_yaw.beta"), 0);
  EXPECT_GE(med_dh.find_parameter("left_joint1.d"), 0);
}

TEST(LinkModel, JacobianMatchesCentralDifferences) {
  for (LinkModel kind : {LinkModel::Dh, LinkModel::Mdh, LinkModel::Urdf}) {
    SCOPED_TRACE(to_string(kind));
    ArmCalibrationModel m(medarm(), "left_arm", model_options(kind));
    m.set_base_reference(tracker_base());
    const Eigen::VectorXd x = perturb_parameters(m, m.nominal_parameters(), {});
    std::vector<int> all;
    for (int i = 0; i < m.num_parameters(); ++i) all.push_back(i);
    for (const Eigen::VectorXd& q : m.random_poses(3, 5)) {
      const Eigen::MatrixXd J = m.jacobian(x, q, all);
      ASSERT_EQ(J.rows(), 6);
      ASSERT_EQ(J.cols(), m.num_parameters());
      for (int c = 0; c < m.num_parameters(); ++c) {
        const double h = 1e-6;
        Eigen::VectorXd xp = x, xm = x;
        xp[c] += h;
        xm[c] -= h;
        const Eigen::Matrix3Xd d =
            (m.markers_in_measurement_frame(xp, q) - m.markers_in_measurement_frame(xm, q)) /
            (2 * h);
        const Eigen::VectorXd numeric = Eigen::Map<const Eigen::VectorXd>(d.data(), 6);
        EXPECT_LT((J.col(c) - numeric).cwiseAbs().maxCoeff(), 1e-7) << m.parameters()[c].name;
      }
    }
  }
}

TEST(LinkModel, RejectsBadMarkerCountsAndChains) {
  ArmModelOptions o;
  o.num_markers = 4;
  EXPECT_NE(error_message_of([&] { ArmCalibrationModel(seed_arm(), "arm", o); }).find("1 to 3"),
            std::string::npos);
  o.num_markers = 2;
  o.marker_guess = {Eigen::Vector3d::Zero()};
  EXPECT_NE(error_message_of([&] {
              ArmCalibrationModel(seed_arm(), "arm", o);
            }).find("1 marker positions given for 2"),
            std::string::npos);
  EXPECT_NE(error_message_of([&] { ArmCalibrationModel(seed_arm(), "nope", {}); }).find("nope"),
            std::string::npos);
}

// ------------------------------------------------------------------------------------------
// Recovery of known parameters

struct Experiment {
  double noise = 2e-5;  // m per coordinate
  int calibration_poses = 150, holdout_poses = 60, outliers = 0;
  bool identifiable_truth_only = true;
  LinkCalibrationOptions options;
};

struct Outcome {
  LinkCalibrationResult result;
  Eigen::VectorXd x_true;
  double noise_level = 0.0;  // RMS of the 3-D noise vector: sqrt(3) sigma
  bool outliers = false;
};

Outcome run_experiment(const ArmCalibrationModel& nominal, const Experiment& e,
                       std::uint64_t seed) {
  const std::vector<Eigen::VectorXd> poses = nominal.random_poses(e.calibration_poses, seed);
  const std::vector<Eigen::VectorXd> held = nominal.random_poses(e.holdout_poses, seed + 1000);
  std::vector<int> columns;
  if (e.identifiable_truth_only) {
    columns = joint_columns(nominal, identifiable(nominal, poses));
    if (columns.empty()) ADD_FAILURE() << "no identifiable joint parameters";
  }
  const Truth truth = make_truth(nominal, seed + 1, columns);
  SimulationOptions sim;
  sim.noise_stddev = e.noise;
  sim.outliers = e.outliers;
  sim.seed = seed + 2;
  const auto calibration = simulate_measurements(truth.model, truth.x, poses, sim);
  sim.outliers = 0;
  sim.seed = seed + 3;
  const auto holdout = simulate_measurements(truth.model, truth.x, held, sim);
  Outcome out{calibrate_links(nominal, calibration, holdout, e.options), truth.x,
              std::sqrt(3.0) * e.noise, e.outliers > 0};
  return out;
}

void expect_recovered(const Outcome& o, bool check_sigma = true) {
  const LinkCalibrationResult& r = o.result;
  EXPECT_EQ(r.status, CalibrationStatus::Converged) << r.message;
  ASSERT_TRUE(r.holdout_after.has_value());
  // Realistic errors: millimetres before, the noise level after.
  EXPECT_GT(r.holdout_before->rmse, 20 * o.noise_level);
  EXPECT_LT(r.holdout_after->rmse, 1.5 * o.noise_level);
  // (The calibration set's RMSE includes the outliers, when there are some.)
  if (!o.outliers) {
    EXPECT_LT(r.calibration_after.rmse, 1.5 * o.noise_level);
  }
  const Scores s = score(r, o.x_true);
  if (check_sigma) {
    EXPECT_LT(s.max_abs_z, 3.0) << s.worst;
    // The covariance is neither optimistic nor pessimistic.
    EXPECT_GT(s.mean_z2, 0.3);
    EXPECT_LT(s.mean_z2, 2.5);
  }
  std::printf(
      "    held out: before %.4f mm, after %.4f mm (noise level %.4f mm); cond %.3g, O1 %.3g; "
      "%d identified, %zu removed\n",
      r.holdout_before->rmse * 1e3, r.holdout_after->rmse * 1e3, o.noise_level * 1e3,
      r.indices.condition_number, r.indices.o1, static_cast<int>(r.identified.size()),
      r.removed.size());
  if (check_sigma)
    std::printf("    truth: max |z| %.2f (%s), mean z^2 %.2f over %d identified parameters\n",
                s.max_abs_z, s.worst.c_str(), s.mean_z2, s.count);
}

TEST(LinkCalibration, SeedArmDhRecoversIdentifiableParameters) {
  const ArmCalibrationModel nominal(seed_arm(), "arm", model_options(LinkModel::Dh));
  Experiment e;
  const Outcome o = run_experiment(nominal, e, 100);
  expect_recovered(o);
  // 4 R + 3 per marker + the base: Everett's count for point measurements.
  EXPECT_EQ(o.result.identified.size(), 4u * 7 + 6 + 3 * 2 - 6);
}

TEST(LinkCalibration, SeedArmDhWithRealisticErrorsEverywhere) {
  // Every joint parameter perturbed, redundant ones too: their effect moves into the kept ones,
  // so only the fit (not the individual values) can be compared with the truth.
  const ArmCalibrationModel nominal(seed_arm(), "arm", model_options(LinkModel::Dh));
  Experiment e;
  e.identifiable_truth_only = false;
  e.noise = 5e-5;
  e.calibration_poses = 100;
  expect_recovered(run_experiment(nominal, e, 200), false);
}

TEST(LinkCalibration, SeedArmMdhAndUrdfModels) {
  for (LinkModel kind : {LinkModel::Mdh, LinkModel::Urdf}) {
    SCOPED_TRACE(to_string(kind));
    const ArmCalibrationModel nominal(seed_arm(), "arm", model_options(kind));
    Experiment e;
    e.noise = 1e-5;
    expect_recovered(run_experiment(nominal, e, 300));
  }
}

TEST(LinkCalibration, MedarmArmUrdfOriginsWithOutliers) {
  const ArmCalibrationModel nominal(medarm(), "left_arm", model_options(LinkModel::Urdf));
  Experiment e;
  e.calibration_poses = 200;
  e.outliers = 4;  // 2 mm each
  const Outcome o = run_experiment(nominal, e, 400);
  expect_recovered(o);
  EXPECT_GE(o.result.downweighted, 4);

  // Without the robust loss the outliers pull the fit off.
  e.options.loss = RobustLoss::None;
  const Outcome plain = run_experiment(nominal, e, 400);
  EXPECT_GT(plain.result.holdout_after->rmse, o.result.holdout_after->rmse);
}

TEST(LinkCalibration, MedarmArmDerivedDhAndCauchy) {
  const ArmCalibrationModel nominal(medarm(), "right_arm", model_options(LinkModel::Dh, 1));
  Experiment e;
  e.options.loss = RobustLoss::Cauchy;
  e.outliers = 3;
  expect_recovered(run_experiment(nominal, e, 500));
}

// A UR5-like arm (standard DH): joints 2, 3 and 4 are parallel.
std::string ur5_yaml() {
  return R"(name: ur5-like
dh:
  convention: standard
  angle_unit: deg
  joints:
    - {name: j1, link: l1, theta: 0, d: 0.089159, a: 0, alpha: 90, lower: -170, upper: 170}
    - {name: j2, link: l2, theta: 0, d: 0, a: -0.425, alpha: 0, lower: -170, upper: 170}
    - {name: j3, link: l3, theta: 0, d: 0, a: -0.39225, alpha: 0, lower: -170, upper: 170}
    - {name: j4, link: l4, theta: 0, d: 0.10915, a: 0, alpha: 90, lower: -170, upper: 170}
    - {name: j5, link: l5, theta: 0, d: 0.09465, a: 0, alpha: -90, lower: -170, upper: 170}
    - {name: j6, link: l6, theta: 0, d: 0.0823, a: 0, alpha: 0, lower: -170, upper: 170}
chains:
  arm: base -> l6
)";
}

TEST(LinkCalibration, ParallelAxesUseHayatiAndDoNotBlowUp) {
  TempDir dir;
  const Robot ur5 = load_robot(dir.write("ur5.yaml", ur5_yaml()));
  const ArmCalibrationModel hayati(ur5, "arm", model_options(LinkModel::Dh));
  ASSERT_GE(hayati.find_parameter("j2.beta"), 0);
  ASSERT_GE(hayati.find_parameter("j3.beta"), 0);
  ASSERT_GE(hayati.find_parameter("j4.d"), 0);
  Experiment e;
  const Outcome o = run_experiment(hayati, e, 600);
  expect_recovered(o);
  // The true axes are tilted (beta), and the estimates stay small and well conditioned.
  EXPECT_NE(o.x_true[hayati.find_parameter("j2.beta")], 0.0);
  EXPECT_LT(o.result.indices.condition_number, 1e3);
  for (const ParameterEstimate& p : o.result.parameters)
    if (p.parameter.group == ParameterGroup::Joint) {
      EXPECT_LT(std::fabs(p.value), p.parameter.unit == ParameterUnit::Length ? 5e-3 : 2 * kDeg)
          << p.parameter.name;
    }

  // Plain DH on the same data: d2, d3, d4 are redundant and the tilts cannot be represented.
  ArmModelOptions plain_options = model_options(LinkModel::Dh);
  plain_options.hayati = false;
  const ArmCalibrationModel plain(ur5, "arm", plain_options);
  const std::vector<Eigen::VectorXd> poses = plain.random_poses(150, 600);
  const Truth truth_h = make_truth(hayati, 601, joint_columns(hayati, identifiable(hayati, poses)));
  SimulationOptions sim;
  const auto data = simulate_measurements(truth_h.model, truth_h.x, poses, sim);
  const LinkCalibrationResult r = calibrate_links(plain, data, {}, {});
  bool found = false;
  for (const RemovedParameter& p : r.removed)
    found =
        found || p.reason.find("j3.d and j2.d are redundant (only their sum") != std::string::npos;
  EXPECT_TRUE(found);
  EXPECT_GT(r.calibration_after.rmse, 5 * std::sqrt(3.0) * sim.noise_stddev);
}

TEST(LinkCalibration, PrismaticJointsInEveryModel) {
  TempDir dir;
  const Robot robot = load_robot(dir.write("prismatic.yaml", R"(name: prismatic-arm
dh:
  angle_unit: deg
  joints:
    - {name: j1, link: l1, d: 0.3, a: 0.05, alpha: -90, lower: -170, upper: 170}
    - {name: j2, link: l2, type: prismatic, theta: -90, d: 0.1, a: 0.0, alpha: 90, lower: 0, upper: 0.3}
    - {name: j3, link: l3, d: 0.05, a: 0.2, alpha: -90, lower: -170, upper: 170}
    - {name: j4, link: l4, d: 0.1, a: 0.0, alpha: 90, lower: -170, upper: 170}
    - {name: j5, link: l5, d: 0.0, a: 0.05, alpha: 0, lower: -170, upper: 170}
)"));
  for (LinkModel kind : {LinkModel::Dh, LinkModel::Mdh, LinkModel::Urdf}) {
    SCOPED_TRACE(to_string(kind));
    const ArmCalibrationModel nominal(robot, "l5", model_options(kind));
    EXPECT_TRUE(nominal.joints()[1].prismatic);
    Experiment e;
    const Outcome o = run_experiment(nominal, e, 650);
    expect_recovered(o);
    TempDir out;
    const ExportedModel ex =
        export_calibrated_robot(o.result.model, o.result.x, out.path().string(), "test");
    EXPECT_EQ(ex.dh_table, kind == LinkModel::Dh);
  }
}

TEST(LinkCalibration, MasksHoldParametersAndKnownBase) {
  const ArmCalibrationModel nominal(seed_arm(), "arm", model_options(LinkModel::Dh, 1));
  const std::vector<Eigen::VectorXd> poses = nominal.random_poses(80, 700);
  // Data in the robot base frame, with known markers: mask base and markers.
  Truth truth{nominal, nominal.nominal_parameters()};
  truth.x = perturb_parameters(nominal, truth.x, {},
                               joint_columns(nominal, identifiable(nominal, poses)));
  const auto data = simulate_measurements(truth.model, truth.x, poses, {});
  LinkCalibrationOptions o;
  o.fixed = {"base.*", "marker1.*", "joint2.alpha"};
  const LinkCalibrationResult r = calibrate_links(nominal, data, {}, o);
  EXPECT_TRUE(r.model.base_reference().isApprox(Eigen::Isometry3d::Identity()));
  for (const ParameterEstimate& p : r.parameters) {
    if (p.parameter.group != ParameterGroup::Joint || p.parameter.name == "joint2.alpha") {
      EXPECT_EQ(p.status, ParameterStatus::Fixed) << p.parameter.name;
    }
  }
  // With the base fixed, joint 1's offset and d are identifiable now.
  EXPECT_EQ(r.parameters[r.model.find_parameter("joint1.theta")].status,
            ParameterStatus::Identified);
  o.free = {"joint3.*"};
  o.fixed.clear();
  const LinkCalibrationResult only = calibrate_links(nominal, data, {}, o);
  for (const ParameterEstimate& p : only.parameters)
    EXPECT_EQ(p.status == ParameterStatus::Fixed, p.parameter.name.rfind("joint3.", 0) != 0)
        << p.parameter.name;
  o.free = {"joint9.*"};
  EXPECT_NE(error_message_of([&] {
              calibrate_links(nominal, data, {}, o);
            }).find("'joint9.*' matches no parameter"),
            std::string::npos);
}

TEST(LinkCalibration, RejectsTooFewMeasurementsAndMismatchedRows) {
  const ArmCalibrationModel nominal(seed_arm(), "arm", model_options(LinkModel::Dh));
  const auto rows =
      simulate_measurements(nominal, nominal.nominal_parameters(), nominal.random_poses(4, 1), {});
  const std::string few = error_message_of([&] { calibrate_links(nominal, rows, {}, {}); });
  EXPECT_NE(few.find("too few"), std::string::npos) << few;
  auto bad = rows;
  bad[1].q.resize(3);
  EXPECT_NE(error_message_of([&] { calibrate_links(nominal, bad, {}, {}); }).find("3 joint values"),
            std::string::npos);
  EXPECT_NE(error_message_of([&] { calibrate_links(nominal, {}, {}, {}); }).find("no calibration"),
            std::string::npos);
}

TEST(LinkCalibration, HoldoutSplitIsSeededAndComplete) {
  const ArmCalibrationModel nominal(seed_arm(), "arm", model_options(LinkModel::Dh));
  auto rows =
      simulate_measurements(nominal, nominal.nominal_parameters(), nominal.random_poses(50, 1), {});
  for (size_t i = 0; i < rows.size(); ++i) rows[i].line = static_cast<int>(i + 1);
  std::vector<ArmMeasurement> a, b, c, d;
  split_holdout(rows, 0.3, 5, a, b);
  split_holdout(rows, 0.3, 5, c, d);
  EXPECT_EQ(a.size(), 35u);
  EXPECT_EQ(b.size(), 15u);
  for (size_t i = 0; i < b.size(); ++i) EXPECT_EQ(b[i].line, d[i].line);
  split_holdout(rows, 0.0, 5, a, b);
  EXPECT_EQ(b.size(), 0u);
  EXPECT_NE(error_message_of([&] { split_holdout(rows, 1.0, 5, a, b); }).find("[0, 1)"),
            std::string::npos);
}

// ------------------------------------------------------------------------------------------
// Export

double max_marker_difference(const Robot& exported, const LinkCalibrationResult& r) {
  const Chain chain = exported.resolve_chain(r.model.chain_spec());
  double worst = 0.0;
  for (const Eigen::VectorXd& q : r.model.random_poses(10, 99)) {
    const Eigen::Matrix3Xd expected = r.model.markers_in_chain_base(r.x, q);
    const Eigen::Isometry3d T = chain.tip_pose(q);
    for (int k = 0; k < r.model.num_markers(); ++k) {
      const Eigen::Vector3d m = r.x.segment<3>(6 + 3 * k);
      worst = std::max(worst, (T * m - expected.col(k)).norm());
    }
  }
  return worst;
}

TEST(LinkExport, SeedArmDhTableRoundTrips) {
  const ArmCalibrationModel nominal(seed_arm(), "arm", model_options(LinkModel::Dh));
  Experiment e;
  const Outcome o = run_experiment(nominal, e, 800);
  TempDir dir;
  const ExportedModel ex =
      export_calibrated_robot(o.result.model, o.result.x, (dir.path() / "cal").string(), "test");
  EXPECT_TRUE(ex.dh_table);
  EXPECT_TRUE(ex.urdf.empty());
  EXPECT_LT(ex.max_fk_difference, 1e-9);
  const Robot r = load_robot(ex.robot_yaml);
  EXPECT_EQ(r.name, "seed-arm");
  EXPECT_LT(max_marker_difference(r, o.result), 1e-9);
  // The calibrated model differs from the nominal one by the identified corrections.
  const Eigen::VectorXd q = nominal.random_poses(1, 3)[0];
  const double moved = (r.resolve_chain("arm").tip_pose(q).translation() -
                        seed_arm().resolve_chain("arm").tip_pose(q).translation())
                           .norm();
  EXPECT_GT(moved, 1e-4);
  EXPECT_FALSE(fs::exists(dir.path() / "cal" / "robot.urdf"));
  for (const auto& entry : fs::directory_iterator(dir.path() / "cal"))
    EXPECT_EQ(entry.path().filename().string().find(".tmp"), std::string::npos);
}

TEST(LinkExport, MedarmUrdfKeepsEverythingElse) {
  const ArmCalibrationModel nominal(medarm(), "left_arm", model_options(LinkModel::Urdf));
  Experiment e;
  e.calibration_poses = 120;
  const Outcome o = run_experiment(nominal, e, 900);
  TempDir dir;
  const ExportedModel ex =
      export_calibrated_robot(o.result.model, o.result.x, dir.path().string(), "test");
  EXPECT_FALSE(ex.dh_table);
  ASSERT_FALSE(ex.urdf.empty());
  EXPECT_TRUE(fs::exists(dir.path() / "robot.srdf"));
  const Robot r = load_robot(ex.robot_yaml);
  EXPECT_LT(max_marker_difference(r, o.result), 1e-9);
  EXPECT_TRUE(r.dual_arm.has_value());
  ASSERT_TRUE(r.srdf.has_value());
  EXPECT_EQ(r.model->links().size(), medarm().model->links().size());
  EXPECT_GE(r.model->find_frame("left_needle_tip"), 0);
  // The right arm is untouched.
  const Eigen::VectorXd q = medarm().model->neutral_configuration();
  const Eigen::Isometry3d a = r.dual_arm->right_pose(q), b = medarm().dual_arm->right_pose(q);
  EXPECT_LT(test::position_error(a, b), 1e-12);
  // Only the <origin> lines of the 8 chain joints changed; everything else is byte for byte.
  auto lines = [](const std::string& path) {
    std::ifstream in(path);
    std::vector<std::string> out;
    for (std::string line; std::getline(in, line);) out.push_back(line);
    return out;
  };
  const std::vector<std::string> before = lines(test::examples_file("robots/medarm/medarm.urdf"));
  const std::vector<std::string> after = lines(ex.urdf);
  ASSERT_EQ(before.size(), after.size());
  int changed = 0;
  for (size_t i = 0; i < before.size(); ++i)
    if (before[i] != after[i]) {
      ++changed;
      EXPECT_NE(after[i].find("<origin xyz="), std::string::npos) << after[i];
    }
  EXPECT_EQ(changed, 8);
  // Collision geometry survives the text edit.
  int collisions = 0;
  for (const Link& l : r.model->links()) collisions += static_cast<int>(l.collisions.size());
  EXPECT_GT(collisions, 10);
}

TEST(LinkExport, DerivedModelsAreWrittenAsUrdf) {
  struct Case {
    const Robot* robot;
    const char* chain;
    LinkModel model;
  };
  for (const Case& c :
       {Case{&seed_arm(), "arm", LinkModel::Mdh}, Case{&seed_arm(), "arm", LinkModel::Urdf},
        Case{&medarm(), "left_arm", LinkModel::Dh}, Case{&medarm(), "right_arm", LinkModel::Mdh}}) {
    SCOPED_TRACE(std::string(c.chain) + " " + to_string(c.model));
    const ArmCalibrationModel nominal(*c.robot, c.chain, model_options(c.model));
    Experiment e;
    e.calibration_poses = 80;
    e.holdout_poses = 10;
    const Outcome o = run_experiment(nominal, e, 1000);
    TempDir dir;
    const ExportedModel ex =
        export_calibrated_robot(o.result.model, o.result.x, dir.path().string(), "test");
    EXPECT_FALSE(ex.dh_table);
    EXPECT_TRUE(ex.warnings.empty());
    EXPECT_LT(max_marker_difference(load_robot(ex.robot_yaml), o.result), 1e-9);
  }
}

TEST(LinkExport, TipSideCorrectionsGoIntoTheFixedToolJoint) {
  // Known markers (masked): the last DH row's tail is identified and must be written.
  const ArmCalibrationModel nominal(medarm(), "left_arm", model_options(LinkModel::Dh));
  Experiment e;
  e.options.fixed = {"marker*"};
  e.calibration_poses = 100;
  const Outcome o = run_experiment(nominal, e, 1100);
  expect_recovered(o, false);  // this test is about the export
  EXPECT_FALSE(o.result.model.calibrated_urdf_tail(o.result.x).isApprox(nominal.urdf_tail(), 1e-9));
  TempDir dir;
  const ExportedModel ex =
      export_calibrated_robot(o.result.model, o.result.x, dir.path().string(), "test");
  EXPECT_TRUE(ex.warnings.empty());
  EXPECT_LT(max_marker_difference(load_robot(ex.robot_yaml), o.result), 1e-9);
}

// ------------------------------------------------------------------------------------------
// The bundled example (examples/calibration/README.md documents this recipe).

struct ExampleData {
  ArmCalibrationModel nominal;
  Truth truth;
  MeasurementTable table;
};

ExampleData example_recipe() {
  ArmModelOptions o;
  o.model = LinkModel::Dh;
  o.num_markers = 2;
  const ArmCalibrationModel nominal(seed_arm(), "arm", o);
  ArmModelOptions with_markers = o;
  with_markers.marker_guess = two_markers();
  Truth truth = make_truth(ArmCalibrationModel(seed_arm(), "arm", with_markers), 2024);
  SimulationOptions sim;
  sim.noise_stddev = 2e-5;
  sim.seed = 11;
  MeasurementTable table;
  table.joint_names = nominal.chain().joint_names();
  table.num_markers = 2;
  table.rows = simulate_measurements(truth.model, truth.x, nominal.random_poses(60, 7), sim);
  return {nominal, truth, table};
}

TEST(LinkExample, BundledDataMatchesItsRecipeAndCalibrates) {
  const ExampleData ex = example_recipe();
  const std::string path = test::examples_file("calibration/seed_arm_tracker.csv");
  if (std::getenv("TRAJCAL_REGENERATE_EXAMPLES")) {
    std::ofstream(path) << format_measurements_csv(
        ex.table, AngleUnit::Deg, LengthUnit::Mm,
        {"Simulated laser-tracker measurements of seed-arm (2 reflectors on the wrist).",
         "Generated by tests/calibration/test_link_calibration.cpp (LinkExample) with the",
         "recipe in examples/calibration/README.md; regenerate with",
         "TRAJCAL_REGENERATE_EXAMPLES=1."});
    std::ostringstream truth;
    for (int i = 0; i < ex.truth.model.num_parameters(); ++i)
      truth << ex.truth.model.parameters()[i].name << " " << ex.truth.x[i] << "\n";
    std::printf("truth:\n%s", truth.str().c_str());
  }
  MeasurementColumns columns;
  columns.joint_names = ex.table.joint_names;
  const MeasurementTable file = load_measurements_csv(path, columns);
  ASSERT_EQ(file.rows.size(), ex.table.rows.size());
  ASSERT_EQ(file.num_markers, 2);
  for (size_t r = 0; r < file.rows.size(); ++r) {
    EXPECT_LT((file.rows[r].q - ex.table.rows[r].q).cwiseAbs().maxCoeff(), 1e-9) << r;
    EXPECT_LT((file.rows[r].markers - ex.table.rows[r].markers).cwiseAbs().maxCoeff(), 1e-9) << r;
  }
  std::vector<ArmMeasurement> calibration, holdout;
  split_holdout(file.rows, 0.3, 1, calibration, holdout);
  const LinkCalibrationResult r = calibrate_links(ex.nominal, calibration, holdout, {});
  EXPECT_EQ(r.status, CalibrationStatus::Converged);
  EXPECT_GT(r.holdout_before->rmse, 1e-3);
  EXPECT_LT(r.holdout_after->rmse, 1.5 * std::sqrt(3.0) * 2e-5);
  // The identified joint parameters match the recipe (the removed ones went into base and
  // markers exactly, so they do not bias the others).
  for (const ParameterEstimate& e : r.parameters) {
    if (e.status != ParameterStatus::Identified || e.parameter.group != ParameterGroup::Joint)
      continue;
    const double truth = ex.truth.x[ex.truth.model.find_parameter(e.parameter.name)];
    EXPECT_LT(std::fabs(e.value - truth), 3 * e.stddev) << e.parameter.name;
  }
  // The markers are found without a guess.
  for (int k = 0; k < 2; ++k)
    EXPECT_LT((r.x.segment<3>(6 + 3 * k) - two_markers()[k]).norm(), 2e-3);
}

}  // namespace
}  // namespace trajcal
