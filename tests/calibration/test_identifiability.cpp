// Identifiability: redundancy detection on constructed Jacobians and on real chains (the known
// redundancies of DH models with base and marker transforms), observability indices, and pose
// selection against random selection.
#include "calibration/identifiability.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>

#include "calibration/link_calibration.hpp"
#include "problems/error.hpp"
#include "tests/support/temp_dir.hpp"

namespace trajcal {
namespace {

using test::error_message_of;

const RemovedParameter* find_removed(const IdentifiabilityResult& r, const std::string& name) {
  for (const RemovedParameter& p : r.removed)
    if (p.name == name) return &p;
  return nullptr;
}

TEST(Identifiability, FindsZeroDuplicateAndCombinedColumns) {
  std::mt19937_64 rng(3);
  std::normal_distribution<double> n;
  Eigen::MatrixXd J(30, 6);
  for (int r = 0; r < 30; ++r)
    for (int c = 0; c < 6; ++c) J(r, c) = n(rng);
  J.col(2) = J.col(0);                   // c = a: only their sum
  J.col(3).setZero();                    // no effect
  J.col(4) = -2.0 * J.col(1);            // scaled copy
  J.col(5) = 0.5 * J.col(0) + J.col(1);  // combination
  const IdentifiabilityResult r = analyse_identifiability(J, {"a", "b", "c", "d", "e", "f"});
  EXPECT_EQ(r.identifiable, (std::vector<int>{0, 1}));
  ASSERT_EQ(r.removed.size(), 4u);
  ASSERT_NE(find_removed(r, "c"), nullptr);
  EXPECT_EQ(find_removed(r, "c")->reason, "c and a are redundant (only their sum is identifiable)");
  EXPECT_NE(find_removed(r, "d")->reason.find("does not affect"), std::string::npos);
  EXPECT_EQ(find_removed(r, "e")->partners, (std::vector<int>{1}));
  EXPECT_NEAR(find_removed(r, "e")->coefficients[0], -2.0, 1e-12);
  EXPECT_NE(find_removed(r, "f")->reason.find("linear combination of"), std::string::npos);
  EXPECT_EQ(find_removed(r, "f")->partners.size(), 2u);
  EXPECT_NEAR(r.normalised_condition_number, 1.0, 0.5);
  EXPECT_NE(error_message_of([&] { analyse_identifiability(J, {"a"}); }).find("1 names"),
            std::string::npos);
}

TEST(Identifiability, ColumnOrderIsThePriority) {
  Eigen::MatrixXd J = Eigen::MatrixXd::Random(12, 2);
  J.col(1) = J.col(0);
  EXPECT_EQ(analyse_identifiability(J, {"keep", "drop"}).identifiable, std::vector<int>{0});
  // Differences: c = -a.
  J.col(1) = -J.col(0);
  EXPECT_NE(analyse_identifiability(J, {"a", "b"}).removed[0].reason.find("difference"),
            std::string::npos);
}

TEST(Observability, IndicesOfKnownSingularValues) {
  Eigen::MatrixXd J = Eigen::MatrixXd::Zero(8, 3);
  J(0, 0) = 4.0;
  J(1, 1) = 2.0;
  J(2, 2) = 1.0;
  const ObservabilityIndices o = observability_indices(J, 4);
  EXPECT_EQ(o.rank, 3);
  EXPECT_NEAR(o.o1, 2.0 / 2.0, 1e-12);  // (4*2*1)^(1/3) / sqrt(4)
  EXPECT_NEAR(o.o2, 0.25, 1e-12);
  EXPECT_NEAR(o.o3, 1.0, 1e-12);
  EXPECT_NEAR(o.o4, 0.25, 1e-12);
  EXPECT_NEAR(o.condition_number, 4.0, 1e-12);
  EXPECT_EQ(parse_observability_index("O3"), ObservabilityIndex::O3);
  EXPECT_NE(error_message_of([] { parse_observability_index("O5"); }).find("O5"),
            std::string::npos);
}

ArmModelOptions one_marker(LinkModel model) {
  ArmModelOptions o;
  o.model = model;
  o.num_markers = 1;
  o.marker_guess = {Eigen::Vector3d(0.02, 0.01, 0.08)};
  return o;
}

TEST(ArmIdentifiability, SeedArmDhRedundancies) {
  const Robot robot = load_robot("seed-arm");
  const ArmCalibrationModel m(robot, "arm", one_marker(LinkModel::Dh));
  const ArmIdentifiability a =
      arm_identifiability(m, m.nominal_parameters(), m.random_poses(60, 1));
  // Everett & Hollerbach: 4 R + 3 for point measurements of a 7R arm with base and tool.
  EXPECT_EQ(a.analysis.identifiable.size(), 31u);
  const RemovedParameter* d1 = find_removed(a.analysis, "joint1.d");
  ASSERT_NE(d1, nullptr);
  EXPECT_EQ(d1->reason, "joint1.d and base.z are redundant (only their sum is identifiable)");
  const RemovedParameter* t1 = find_removed(a.analysis, "joint1.theta");
  ASSERT_NE(t1, nullptr);
  EXPECT_EQ(t1->reason, "joint1.theta and base.rz are redundant (only their sum is identifiable)");
  for (const char* p : {"joint7.theta", "joint7.beta", "joint7.a", "joint7.alpha"}) {
    const RemovedParameter* r = find_removed(a.analysis, p);
    ASSERT_NE(r, nullptr) << p;
    for (int partner : r->partners)
      EXPECT_EQ(m.parameters()[partner].group, ParameterGroup::Marker) << r->reason;
  }
  EXPECT_GT(a.indices.o1, 0.0);
  EXPECT_LT(a.indices.condition_number, 1e3);
}

TEST(ArmIdentifiability, ParallelAxesWithoutHayatiHaveRedundantD) {
  test::TempDir dir;
  // Joints 2 and 3 are parallel (alpha2 = 0); the later axes are not, so d3 is not a marker's.
  const Robot robot = load_robot(dir.write("parallel.yaml", R"(name: parallel
dh:
  angle_unit: deg
  joints:
    - {name: j1, link: l1, d: 0.3, a: 0.0, alpha: 90, lower: -170, upper: 170}
    - {name: j2, link: l2, d: 0.05, a: 0.4, alpha: 0, lower: -170, upper: 170}
    - {name: j3, link: l3, d: 0.02, a: 0.3, alpha: 90, lower: -170, upper: 170}
    - {name: j4, link: l4, d: 0.1, a: 0.05, alpha: -90, lower: -170, upper: 170}
    - {name: j5, link: l5, d: 0.08, a: 0.0, alpha: 0, lower: -170, upper: 170}
)"));
  ArmModelOptions o = one_marker(LinkModel::Dh);
  o.hayati = false;
  const ArmCalibrationModel plain(robot, "l5", o);
  const ArmIdentifiability a =
      arm_identifiability(plain, plain.nominal_parameters(), plain.random_poses(60, 2));
  const RemovedParameter* d3 = find_removed(a.analysis, "j3.d");
  ASSERT_NE(d3, nullptr);
  EXPECT_EQ(d3->reason, "j3.d and j2.d are redundant (only their sum is identifiable)");
  // With Hayati's beta instead of d2, d3 is identifiable and so is the tilt.
  const ArmCalibrationModel hayati(robot, "l5", one_marker(LinkModel::Dh));
  ASSERT_GE(hayati.find_parameter("j2.beta"), 0);
  const ArmIdentifiability h =
      arm_identifiability(hayati, hayati.nominal_parameters(), hayati.random_poses(60, 2));
  EXPECT_EQ(h.analysis.identifiable.size(), a.analysis.identifiable.size() + 1);
  EXPECT_EQ(find_removed(h.analysis, "j2.beta"), nullptr);
  EXPECT_EQ(find_removed(h.analysis, "j3.d"), nullptr);
}

TEST(ArmIdentifiability, UrdfOriginsOfMedarm) {
  const Robot robot = load_robot("medarm");
  const ArmCalibrationModel m(robot, "left_arm", one_marker(LinkModel::Urdf));
  const ArmIdentifiability a =
      arm_identifiability(m, m.nominal_parameters(), m.random_poses(80, 3));
  // 4 n + 3 for point measurements (8 revolute joints), whatever parameterisation.
  EXPECT_EQ(a.analysis.identifiable.size(), 4u * 8 + 3);
  // Translation along the first axis is the base's.
  const RemovedParameter* z = find_removed(a.analysis, "torso_yaw.z");
  ASSERT_NE(z, nullptr);
  EXPECT_EQ(z->reason, "torso_yaw.z and base.z are redundant (only their sum is identifiable)");
}

TEST(PoseSelection, BeatsRandomSelectionOnO1) {
  const Robot robot = load_robot("seed-arm");
  const ArmCalibrationModel m(robot, "arm", one_marker(LinkModel::Dh));
  const Eigen::VectorXd x = m.nominal_parameters();
  const std::vector<Eigen::VectorXd> candidates = m.random_poses(300, 4);
  const std::vector<int> columns = arm_identifiability(m, x, candidates).analysis.identifiable;
  const int count = 20;
  const PoseSelectionResult best = select_calibration_poses(m, x, candidates, columns, count);
  EXPECT_EQ(best.selected.size(), static_cast<size_t>(count));
  EXPECT_GE(best.value, best.greedy_value);
  // The same blocks for random subsets.
  std::vector<Eigen::MatrixXd> blocks;
  const Eigen::VectorXd scale = m.parameter_scale();
  for (const Eigen::VectorXd& q : candidates) {
    Eigen::MatrixXd J = m.jacobian(x, q, columns);
    for (size_t k = 0; k < columns.size(); ++k) J.col(k) /= scale[columns[k]];
    blocks.push_back(J);
  }
  std::mt19937_64 rng(9);
  double best_random = 0.0;
  std::vector<double> random_o1;
  for (int trial = 0; trial < 50; ++trial) {
    std::vector<int> all(candidates.size());
    for (size_t i = 0; i < all.size(); ++i) all[i] = static_cast<int>(i);
    std::shuffle(all.begin(), all.end(), rng);
    all.resize(count);
    random_o1.push_back(subset_indices(blocks, all).o1);
    best_random = std::max(best_random, random_o1.back());
  }
  std::sort(random_o1.begin(), random_o1.end());
  const double median_random = random_o1[random_o1.size() / 2];
  std::printf(
      "    O1: selected %.4g (greedy %.4g, %d exchanges); 50 random subsets: median %.4g, "
      "best %.4g\n",
      best.value, best.greedy_value, best.exchanges, median_random, best_random);
  EXPECT_GT(best.value, best_random);
  EXPECT_GT(best.value, 1.15 * median_random);
}

TEST(PoseSelection, OtherIndicesAndBadCounts) {
  std::mt19937_64 rng(5);
  std::normal_distribution<double> n;
  std::vector<Eigen::MatrixXd> blocks;
  for (int c = 0; c < 60; ++c) {
    Eigen::MatrixXd J(3, 5);
    for (int r = 0; r < 3; ++r)
      for (int k = 0; k < 5; ++k) J(r, k) = n(rng) * (k + 1);
    blocks.push_back(J);
  }
  for (ObservabilityIndex index :
       {ObservabilityIndex::O2, ObservabilityIndex::O3, ObservabilityIndex::O4}) {
    PoseSelectionOptions o;
    o.index = index;
    const PoseSelectionResult r = select_poses(blocks, 8, o);
    EXPECT_GE(r.value, r.greedy_value * (1 - 1e-12)) << to_string(index);
    EXPECT_GT(r.value, subset_indices(blocks, {0, 1, 2, 3, 4, 5, 6, 7}).value(index));
  }
  EXPECT_NE(error_message_of([&] { select_poses(blocks, 61); }).find("61 of 60"),
            std::string::npos);
  EXPECT_NE(error_message_of([&] { select_poses(blocks, 0); }).find("cannot choose"),
            std::string::npos);
}

}  // namespace
}  // namespace trajcal
