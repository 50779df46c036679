// planners/collision.cpp: our checker against brute-force FCL (every non-allowed pair through
// fcl::collide / fcl::distance on objects posed from whole-tree FK) and against the
// MoveIt-style baseline checker, on Baxter in MotionBenchMaker scenes and on medarm.
#include <fcl/fcl.h>
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <random>

#include "benches/baselines/moveit_fcl_baseline.hpp"
#include "planners/collision.hpp"
#include "problems/kinematics.hpp"
#include "problems/robot.hpp"
#include "tests/support/temp_dir.hpp"
#include "tests/support/test_support.hpp"

namespace trajcal {
namespace {

namespace fs = std::filesystem;

// Brute force: FCL objects posed from the whole-tree FK, every pair the model checks.
class BruteForce {
 public:
  explicit BruteForce(std::shared_ptr<const CollisionModel> cm)
      : cm_(std::move(cm)), kin_(cm_->model()) {
    for (const auto& s : cm_->robot_shapes())
      robot_.push_back(std::make_unique<fcl::CollisionObject<double>>(s.geometry));
  }
  void pose(const Eigen::VectorXd& q) {
    forward_kinematics(cm_->model(), kin_, q);
    const auto& shapes = cm_->robot_shapes();
    for (size_t s = 0; s < shapes.size(); ++s) {
      const Eigen::Isometry3d T =
          kin_.link_pose[cm_->bodies()[shapes[s].body].links.front()] * shapes[s].offset;
      robot_[s]->setTransform(fcl::Transform3<double>(T.matrix()));
      robot_[s]->computeAABB();
    }
  }
  template <typename F>
  void for_each_pair(F f) {
    const auto& shapes = cm_->robot_shapes();
    for (size_t s = 0; s < shapes.size(); ++s)
      for (size_t w = 0; w < cm_->world_shapes().size(); ++w)
        if (shapes[s].world_mask[w])
          f(robot_[s].get(), cm_->world_shapes()[w].object_fcl.get(), 1.0);
    for (const auto& p : cm_->self_pairs()) f(robot_[p.a].get(), robot_[p.b].get(), 2.0);
  }
  bool in_collision(const Eigen::VectorXd& q) {
    pose(q);
    bool hit = false;
    for_each_pair([&](auto* a, auto* b, double) {
      if (hit) return;
      fcl::CollisionRequest<double> req;
      fcl::CollisionResult<double> res;
      fcl::collide(a, b, req, res);
      hit = res.isCollision();
    });
    return hit;
  }
  // Smallest distance, and the smallest distance scaled for padding (pairs of two robot
  // shapes get twice the padding).
  double distance(const Eigen::VectorXd& q, double padding, bool* within_padding) {
    pose(q);
    double best = std::numeric_limits<double>::infinity();
    bool within = false;
    for_each_pair([&](auto* a, auto* b, double factor) {
      fcl::DistanceRequest<double> req;
      fcl::DistanceResult<double> res;
      fcl::distance(a, b, req, res);
      const double d = std::max(res.min_distance, 0.0);
      best = std::min(best, d);
      if (d <= factor * padding) within = true;
    });
    if (within_padding) *within_padding = within;
    return best;
  }

 private:
  std::shared_ptr<const CollisionModel> cm_;
  KinematicsData kin_;
  std::vector<std::unique_ptr<fcl::CollisionObject<double>>> robot_;
};

struct BaxterFixture {
  Robot robot;
  Srdf srdf;
  std::vector<Scene> scenes;
};

const BaxterFixture* baxter() {
  static std::optional<BaxterFixture> fixture;
  static bool tried = false;
  if (tried) return fixture ? &*fixture : nullptr;
  tried = true;
  const auto urdf = test::shared_file("robots/baxter/baxter_spherized.urdf");
  const auto srdf = test::shared_file("robots/baxter/baxter.srdf");
  const auto archive = test::shared_file("benchmarks/mbm-baxter/problems.tar.bz2");
  if (!urdf || !srdf || !archive) return nullptr;
  static test::TempDir dir("trajcal-collision");
  const std::string set = "problems/bookshelf_tall_both_arms_hard_baxter/";
  std::string files;
  for (const char* n : {"0001", "0100", "0250", "0400"}) files += " " + set + "scene" + n + ".yaml";
  const std::string cmd = "tar -xjf '" + *archive + "' -C '" + dir.path().string() + "'" + files;
  if (std::system(cmd.c_str()) != 0) return nullptr;
  BaxterFixture f{load_robot(*urdf), load_srdf_file(*srdf), {}};
  for (const char* n : {"0001", "0100", "0250", "0400"})
    f.scenes.push_back(
        load_moveit_scene_file((dir.path() / (set + "scene" + n + ".yaml")).string()));
  fixture = std::move(f);
  return &*fixture;
}

// Configurations where the exact answer is ambiguous up to rounding are skipped.
constexpr double kContactBand = 1e-7;

TEST(Collision, BaxterInMotionBenchMakerScenesEqualsBruteForceFclAndMoveItStyle) {
  const BaxterFixture* f = baxter();
  if (!f)
    GTEST_SKIP() << "needs ../shared/robots/baxter and benchmarks/mbm-baxter ("
                 << test::shared_dir() << ")";
  std::mt19937_64 rng(7);
  int collisions = 0, free = 0;
  for (const Scene& scene : f->scenes) {
    auto cm = std::make_shared<CollisionModel>(f->robot.model, &f->srdf, scene);
    CollisionChecker ours(cm);
    BruteForce brute(cm);
    MoveItStyleChecker moveit(cm);
    for (int k = 0; k < 400; ++k) {
      const Eigen::VectorXd q = test::random_configuration(f->robot.model->lower_limits(),
                                                           f->robot.model->upper_limits(), rng);
      const double d = brute.distance(q, 0.0, nullptr);
      if (d > 0.0 && d < kContactBand) continue;
      const bool expected = brute.in_collision(q);
      ASSERT_EQ(ours.in_collision(q), expected) << "sample " << k;
      ASSERT_EQ(moveit.in_collision(q), expected) << "sample " << k;
      expected ? ++collisions : ++free;
    }
  }
  // Both answers occur, so the comparison means something.
  EXPECT_GT(collisions, 100);
  EXPECT_GT(free, 100);
}

// Successive close states, as a planner's motion checks ask them: the checker poses bodies on
// demand and tests the last colliding pair first; the answers must stay the brute-force ones
// (including the contact it names being a real contact).
TEST(Collision, CorrelatedStatesAlongSegmentsEqualBruteForce) {
  const BaxterFixture* f = baxter();
  if (!f) GTEST_SKIP() << "needs ../shared Baxter files";
  std::mt19937_64 rng(13);
  int collisions = 0, free = 0;
  for (const Scene& scene : f->scenes) {
    auto cm = std::make_shared<CollisionModel>(f->robot.model, &f->srdf, scene);
    CollisionChecker ours(cm);
    BruteForce brute(cm);
    Eigen::VectorXd a = test::random_configuration(f->robot.model->lower_limits(),
                                                   f->robot.model->upper_limits(), rng);
    for (int segment = 0; segment < 12; ++segment) {
      const Eigen::VectorXd b = test::random_configuration(f->robot.model->lower_limits(),
                                                           f->robot.model->upper_limits(), rng);
      const int steps = static_cast<int>(std::ceil((b - a).cwiseAbs().maxCoeff() / 0.05));
      for (int i = 0; i <= steps; ++i) {
        const Eigen::VectorXd q = a + (b - a) * (static_cast<double>(i) / steps);
        const double d = brute.distance(q, 0.0, nullptr);
        if (d > 0.0 && d < kContactBand) continue;
        const bool expected = brute.in_collision(q);
        Contact contact;
        ASSERT_EQ(ours.in_collision(q, contact), expected)
            << "segment " << segment << " step " << i;
        ASSERT_EQ(ours.in_collision(q), expected) << "segment " << segment << " step " << i;
        if (expected) {
          EXPECT_FALSE(contact.a.empty());
          EXPECT_FALSE(contact.b.empty());
        }
        expected ? ++collisions : ++free;
      }
      a = b;
    }
  }
  EXPECT_GT(collisions, 100);
  EXPECT_GT(free, 100);
}

TEST(Collision, ClearanceAndPaddingEqualBruteForceFclDistance) {
  const BaxterFixture* f = baxter();
  if (!f) GTEST_SKIP() << "needs ../shared Baxter files";
  auto cm = std::make_shared<CollisionModel>(f->robot.model, &f->srdf, f->scenes[0]);
  CollisionChecker ours(cm);
  BruteForce brute(cm);
  std::mt19937_64 rng(11);
  int checked = 0;
  for (int k = 0; k < 300; ++k) {
    const Eigen::VectorXd q = test::random_configuration(f->robot.model->lower_limits(),
                                                         f->robot.model->upper_limits(), rng);
    const double padding = 0.01;
    bool within = false;
    const double d = brute.distance(q, padding, &within);
    if (d > 0.0) {
      EXPECT_NEAR(ours.clearance(q), d, 1e-6) << "sample " << k;
      ++checked;
    } else {
      EXPECT_LE(ours.clearance(q), 1e-9);
    }
    EXPECT_EQ(ours.in_collision(q, padding), within) << "sample " << k;
  }
  EXPECT_GT(checked, 50);
}

TEST(Collision, MedarmPrimitivesEqualBruteForce) {
  Robot robot = load_robot("medarm");
  Scene scene;
  SceneObject table{"table", {}};
  SceneShape box;
  box.type = GeometryType::Box;
  box.box_size = Eigen::Vector3d(0.8, 1.2, 0.04);
  box.pose.translation() = Eigen::Vector3d(0.8, 0.0, 0.3);
  table.shapes.push_back(box);
  SceneShape cyl;
  cyl.type = GeometryType::Cylinder;
  cyl.radius = 0.05;
  cyl.length = 0.3;
  cyl.pose =
      Eigen::Translation3d(0.55, 0.25, 0.5) * Eigen::AngleAxisd(0.7, Eigen::Vector3d::UnitX());
  SceneObject bottle{"bottle", {cyl}};
  SceneShape ball;
  ball.type = GeometryType::Sphere;
  ball.radius = 0.08;
  ball.pose.translation() = Eigen::Vector3d(0.55, -0.3, 0.6);
  SceneObject sphere{"ball", {ball}};
  scene.objects = {table, bottle, sphere};
  auto cm =
      std::make_shared<CollisionModel>(robot.model, robot.srdf ? &*robot.srdf : nullptr, scene);
  ASSERT_FALSE(cm->robot_shapes().empty());
  CollisionChecker ours(cm);
  {
    Contact c;
    const bool hit = ours.in_collision(robot.model->neutral_configuration(), c);
    EXPECT_FALSE(hit) << "neutral pose: " << c.a << " - " << c.b;
  }
  BruteForce brute(cm);
  MoveItStyleChecker moveit(cm);
  std::mt19937_64 rng(3);
  int collisions = 0, free = 0;
  for (int k = 0; k < 1500; ++k) {
    const Eigen::VectorXd q =
        test::random_configuration(robot.model->lower_limits(), robot.model->upper_limits(), rng);
    if (const double d = brute.distance(q, 0.0, nullptr); d > 0.0 && d < kContactBand) continue;
    const bool expected = brute.in_collision(q);
    ASSERT_EQ(ours.in_collision(q), expected) << "sample " << k;
    ASSERT_EQ(moveit.in_collision(q), expected) << "sample " << k;
    expected ? ++collisions : ++free;
  }
  EXPECT_GT(collisions, 50);
  EXPECT_GT(free, 50);
}

TEST(Collision, SceneAllowedPairsAreNotChecked) {
  Robot robot = load_robot("medarm");
  Scene scene;
  SceneShape big;
  big.type = GeometryType::Box;
  big.box_size = Eigen::Vector3d(4, 4, 4);  // swallows the whole robot
  scene.objects.push_back({"block", {big}});
  const Eigen::VectorXd q = robot.model->neutral_configuration();
  {
    auto cm =
        std::make_shared<CollisionModel>(robot.model, robot.srdf ? &*robot.srdf : nullptr, scene);
    CollisionChecker checker(cm);
    Contact contact;
    EXPECT_TRUE(checker.in_collision(q, contact));
    EXPECT_EQ(contact.b, "block");
  }
  for (const auto& link : robot.model->links()) scene.allowed.allow(link.name, "block");
  auto cm =
      std::make_shared<CollisionModel>(robot.model, robot.srdf ? &*robot.srdf : nullptr, scene);
  CollisionChecker checker(cm);
  EXPECT_FALSE(checker.in_collision(q));
}

TEST(Collision, LeverArmsBoundEveryShapeDisplacement) {
  Robot robot = load_robot("medarm");
  auto cm = std::make_shared<CollisionModel>(robot.model, nullptr, Scene{});
  BruteForce brute(cm);
  KinematicsData kin(*robot.model);
  std::mt19937_64 rng(5);
  const auto& shapes = cm->robot_shapes();
  const auto points = [&](const Eigen::VectorXd& q) {
    forward_kinematics(*robot.model, kin, q);
    std::vector<Eigen::Vector3d> p;
    for (const auto& s : shapes) {
      const Eigen::Isometry3d T = kin.link_pose[cm->bodies()[s.body].links.front()] * s.offset;
      // The shape's origin and the ends of its local axes at its bounding radius.
      p.push_back(T.translation());
      for (int a = 0; a < 3; ++a) p.push_back(T * (s.bound_radius * Eigen::Vector3d::Unit(a)));
    }
    return p;
  };
  for (int k = 0; k < 500; ++k) {
    const Eigen::VectorXd q =
        test::random_configuration(robot.model->lower_limits(), robot.model->upper_limits(), rng);
    Eigen::VectorXd dq = Eigen::VectorXd::Random(q.size()) * 0.05;
    const double bound = dq.cwiseAbs().dot(cm->lever_arms());
    const auto a = points(q), b = points(q + dq);
    double moved = 0.0;
    for (size_t i = 0; i < a.size(); ++i) moved = std::max(moved, (a[i] - b[i]).norm());
    ASSERT_LE(moved, bound + 1e-12);
  }
}

TEST(Collision, GeneratedDisabledPairsMakeTheNeutralPoseValid) {
  Robot robot = load_robot("medarm");
  DisabledCollisionsParams params;
  params.samples = 300;
  const Srdf generated = generate_disabled_collisions(robot.model, params);
  int adjacent = 0;
  for (const auto& d : generated.disabled_collisions) adjacent += d.reason == "Adjacent";
  EXPECT_GT(adjacent, 0);
  auto cm = std::make_shared<CollisionModel>(robot.model, &generated, Scene{});
  CollisionChecker checker(cm);
  EXPECT_FALSE(checker.in_collision(robot.model->neutral_configuration()));
  EXPECT_NE(srdf_to_xml(generated).find("disable_collisions"), std::string::npos);
}

TEST(Collision, BaxterSrdfAloneNeedsTheRigidBodyRule) {
  const BaxterFixture* f = baxter();
  if (!f) GTEST_SKIP() << "needs ../shared Baxter files";
  auto cm = std::make_shared<CollisionModel>(f->robot.model, &f->srdf, Scene{});
  // Links joined by fixed joints (e.g. *_finger_2 the SRDF never mentions) are one body and
  // never checked against each other, so the zero pose is collision-free.
  CollisionChecker checker(cm);
  Contact contact;
  EXPECT_FALSE(checker.in_collision(Eigen::VectorXd::Zero(f->robot.model->nq()), contact))
      << contact.a << " - " << contact.b;
  for (const auto& p : cm->self_pairs())
    EXPECT_NE(cm->robot_shapes()[p.a].body, cm->robot_shapes()[p.b].body);
}

TEST(Collision, BadGeometryGivesClearErrors) {
  Robot robot = load_robot("medarm");
  Scene scene;
  SceneShape empty_mesh;
  empty_mesh.type = GeometryType::Mesh;
  empty_mesh.mesh = std::make_shared<TriangleMesh>();
  scene.objects.push_back({"part", {empty_mesh}});
  try {
    CollisionModel cm(robot.model, nullptr, scene);
    FAIL() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("part"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace trajcal
