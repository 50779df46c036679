// Planning scenes and motion-plan requests (problems/scene.cpp): every MotionBenchMaker Baxter
// scene and request, hand-written MoveIt and compact scenes, binary and ASCII STL, and the
// error messages of the loaders.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <memory>
#include <optional>
#include <random>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "problems/error.hpp"
#include "problems/scene.hpp"
#include "tests/support/temp_dir.hpp"
#include "tests/support/test_support.hpp"

namespace trajcal::test {
namespace {

namespace fs = std::filesystem;

bool contains(const std::string& haystack, const std::string& needle) {
  return haystack.find(needle) != std::string::npos;
}

// 1-based line of the text's "# <--" marker.
int marked_line(const std::string& text) {
  const size_t at = text.find("# <--");
  if (at == std::string::npos) return -1;
  return 1 + static_cast<int>(std::count(text.begin(), text.begin() + at, '\n'));
}

using Triangle = std::array<Eigen::Vector3f, 3>;

std::vector<Triangle> tetrahedron() {
  const Eigen::Vector3f a(0, 0, 0), b(1, 0, 0), c(0, 1, 0), d(0, 0, 1);
  return {{a, c, b}, {a, b, d}, {a, d, c}, {b, c, d}};
}

void put_le32(std::string& out, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) out.push_back(static_cast<char>((v >> (8 * i)) & 0xff));
}

void put_float(std::string& out, float f) {
  std::uint32_t bits;
  std::memcpy(&bits, &f, sizeof bits);
  put_le32(out, bits);
}

std::string binary_stl(const std::vector<Triangle>& triangles,
                       const std::string& header = "trajcal test mesh") {
  std::string out = header;
  out.resize(80, ' ');
  put_le32(out, static_cast<std::uint32_t>(triangles.size()));
  for (const Triangle& t : triangles) {
    for (int k = 0; k < 3; ++k) put_float(out, 0.0f);
    for (const Eigen::Vector3f& v : t)
      for (int k = 0; k < 3; ++k) put_float(out, v[k]);
    out += std::string(2, '\0');
  }
  return out;
}

std::string ascii_stl(const std::vector<Triangle>& triangles) {
  std::ostringstream out;
  out.precision(9);
  out << "solid part\n";
  for (const Triangle& t : triangles) {
    out << "  facet normal 0 0 0\n    outer loop\n";
    for (const Eigen::Vector3f& v : t)
      out << "      vertex " << v.x() << " " << v.y() << " " << v.z() << "\n";
    out << "    endloop\n  endfacet\n";
  }
  out << "endsolid part\n";
  return out.str();
}

void expect_mesh_is(const TriangleMesh& mesh, const std::vector<Triangle>& triangles,
                    const Eigen::Vector3d& scale) {
  ASSERT_EQ(mesh.triangles.size(), triangles.size());
  for (size_t t = 0; t < triangles.size(); ++t) {
    for (int k = 0; k < 3; ++k) {
      const int index = mesh.triangles[t][k];
      ASSERT_GE(index, 0);
      ASSERT_LT(index, static_cast<int>(mesh.vertices.size()));
      const Eigen::Vector3d expected = triangles[t][k].cast<double>().cwiseProduct(scale);
      EXPECT_LT((mesh.vertices[index] - expected).norm(), 1e-12) << "triangle " << t;
    }
  }
}

void expect_pose(const Eigen::Isometry3d& pose, const Eigen::Vector3d& p, const Eigen::Matrix3d& R,
                 double tol = 1e-12) {
  EXPECT_LT((pose.translation() - p).norm(), tol) << pose.translation().transpose();
  EXPECT_LT((pose.linear() - R).norm(), tol) << "\n" << pose.linear();
}

// ---------------------------------------------------------------------------------------
// MotionBenchMaker Baxter problems (../shared/benchmarks/mbm-baxter)

const char* const kMbmSets[] = {"easy", "medium", "hard"};
const char* const kShelves[] = {"shelf_bottom", "shelf_middle_bottom", "shelf_middle_top",
                                "shelf_top",    "side_left",           "side_right"};
const char* const kMbmTarball = "benchmarks/mbm-baxter/problems.tar.bz2";

// The unpacked problems, shared by the test processes: unpacked once into the temporary
// directory (into a staging folder renamed into place, so concurrent tests are safe). Empty
// when the tarball is absent; throws when it cannot be unpacked.
std::string mbm_problems_dir() {
  const std::optional<std::string> tarball = shared_file(kMbmTarball);
  if (!tarball) return "";
  const fs::path target =
      fs::temp_directory_path() / ("trajcal-mbm-baxter-" + std::to_string(fs::file_size(*tarball)));
  std::error_code ec;
  if (fs::is_directory(target / "problems", ec)) return target.string();
  const fs::path staging = target.string() + ".unpacking-" + std::to_string(std::random_device()());
  fs::create_directories(staging);
  const std::string command = "tar xjf '" + *tarball + "' -C '" + staging.string() + "' 2>&1";
  const bool unpacked = std::system(command.c_str()) == 0;
  if (unpacked) fs::rename(staging, target, ec);
  fs::remove_all(staging, ec);
  if (!fs::is_directory(target / "problems", ec))
    throw std::runtime_error("cannot unpack " + *tarball + " into " + target.string());
  return target.string();
}

class SceneMbmBaxter : public ::testing::Test {
 protected:
  void SetUp() override {
    static const std::string dir = mbm_problems_dir();
    if (dir.empty())
      GTEST_SKIP() << shared_dir() << "/" << kMbmTarball
                   << " is absent: MotionBenchMaker problems not checked";
    dir_ = dir;
  }

  // Sorted sceneNNNN.yaml or requestNNNN.yaml files of one set.
  std::vector<std::string> files(const std::string& set, const std::string& stem) const {
    const fs::path folder =
        fs::path(dir_) / "problems" / ("bookshelf_tall_both_arms_" + set + "_baxter");
    std::vector<std::string> out;
    for (const auto& entry : fs::directory_iterator(folder)) {
      const std::string name = entry.path().filename().string();
      if (name.rfind(stem, 0) == 0 && entry.path().extension() == ".yaml")
        out.push_back(entry.path().string());
    }
    std::sort(out.begin(), out.end());
    return out;
  }

  std::string dir_;
};

class SceneMbmBaxterSet : public SceneMbmBaxter,
                          public ::testing::WithParamInterface<const char*> {};

std::string read_text(const std::string& path) {
  std::ifstream in(path);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

std::vector<std::string> split_flow_list(const std::string& line) {
  std::vector<std::string> out;
  const size_t open = line.find('['), close = line.rfind(']');
  std::stringstream items(line.substr(open + 1, close - open - 1));
  std::string item;
  while (std::getline(items, item, ',')) {
    const size_t b = item.find_first_not_of(' '), e = item.find_last_not_of(' ');
    out.push_back(item.substr(b, e - b + 1));
  }
  return out;
}

// Independent reading of MBM's allowed_collision_matrix straight from the text (one flow list
// of names, one flow list of booleans per row).
struct TextAcm {
  std::vector<std::string> names;
  std::set<std::pair<std::string, std::string>> pairs;
};

TextAcm text_acm(const std::string& text) {
  TextAcm acm;
  std::vector<std::vector<std::string>> rows;
  std::istringstream lines(text);
  std::string line;
  while (std::getline(lines, line)) {
    const size_t b = line.find_first_not_of(' ');
    if (b == std::string::npos) continue;
    if (line.compare(b, 14, "entry_names: [") == 0) acm.names = split_flow_list(line);
    if (line.compare(b, 7, "- [true") == 0 || line.compare(b, 8, "- [false") == 0)
      rows.push_back(split_flow_list(line));
  }
  for (size_t i = 0; i < rows.size() && i < acm.names.size(); ++i)
    for (size_t j = 0; j < rows[i].size() && j < acm.names.size(); ++j)
      if (rows[i][j] == "true" && i != j) acm.pairs.insert(std::minmax(acm.names[i], acm.names[j]));
  return acm;
}

TEST_P(SceneMbmBaxterSet, EveryScene) {
  size_t scenes = 0;
  for (const std::string& path : files(GetParam(), "scene")) {
    SCOPED_TRACE(path);
    Scene scene;
    ASSERT_NO_THROW(scene = load_moveit_scene_file(path));
    ASSERT_EQ(scene.source, path);
    ASSERT_GT(scene.objects.size(), 0u);
    for (const char* shelf : kShelves) {
      const SceneObject* object = scene.find(shelf);
      ASSERT_NE(object, nullptr) << shelf;
      ASSERT_EQ(object->shapes.size(), 1u);
      const SceneShape& box = object->shapes[0];
      EXPECT_EQ(box.type, GeometryType::Box);
      EXPECT_GT(box.box_size.minCoeff(), 0.0);
      EXPECT_TRUE(box.pose.matrix().allFinite());
    }
    int cans = 0;
    for (const SceneObject& object : scene.objects) {
      ASSERT_EQ(object.shapes.size(), 1u) << object.id;
      const SceneShape& shape = object.shapes[0];
      EXPECT_LT(
          (shape.pose.linear().transpose() * shape.pose.linear() - Eigen::Matrix3d::Identity())
              .norm(),
          1e-12);
      if (object.id.rfind("Can", 0) != 0) continue;
      ++cans;
      EXPECT_EQ(shape.type, GeometryType::Cylinder) << object.id;
      EXPECT_DOUBLE_EQ(shape.radius, 0.03) << object.id;
      EXPECT_DOUBLE_EQ(shape.length, 0.14) << object.id;
    }
    EXPECT_GT(cans, 0);
    EXPECT_EQ(scene.objects.size(), 6u + cans);

    const TextAcm acm = text_acm(read_text(path));
    EXPECT_EQ(acm.names.size(), 46u);
    EXPECT_EQ(scene.allowed.pairs(), acm.pairs);
    EXPECT_TRUE(scene.allowed.allowed("pedestal", "left_upper_shoulder"));
    if (HasFailure()) return;
    ++scenes;
  }
  EXPECT_EQ(scenes, 600u);
}

INSTANTIATE_TEST_SUITE_P(Scene, SceneMbmBaxterSet, ::testing::ValuesIn(kMbmSets),
                         [](const auto& info) { return std::string(info.param); });

TEST_F(SceneMbmBaxter, FirstEasySceneValues) {
  const std::vector<std::string> scenes = files("easy", "scene");
  ASSERT_FALSE(scenes.empty());
  const Scene scene = load_scene_file(scenes.front());
  const SceneObject* can = scene.find("Can1");
  ASSERT_NE(can, nullptr);
  expect_pose(can->shapes[0].pose, {1.309383135219835, -0.3920849820816763, 0.3799999999999999},
              Eigen::Matrix3d::Identity());
  const SceneObject* side = scene.find("side_left");
  ASSERT_NE(side, nullptr);
  EXPECT_LT((side->shapes[0].box_size - Eigen::Vector3d(1.3, 0.04, 1.64)).norm(), 1e-15);
  expect_pose(side->shapes[0].pose, {1.409383135219835, -0.4585220406510596, -0.18},
              Eigen::Matrix3d::Identity());
  EXPECT_EQ(scene.find("Can99"), nullptr);
}

TEST_F(SceneMbmBaxter, EveryRequest) {
  size_t requests = 0;
  for (const char* set : kMbmSets) {
    for (const std::string& path : files(set, "request")) {
      SCOPED_TRACE(path);
      MotionPlanRequest request;
      ASSERT_NO_THROW(request = load_motion_plan_request_file(path));
      EXPECT_EQ(request.source, path);
      EXPECT_EQ(request.group_name, "both_arms");
      EXPECT_EQ(request.planner_id, "RRTConnectkConfigDefault");
      EXPECT_EQ(request.allowed_planning_time, 60.0);
      EXPECT_EQ(request.num_planning_attempts, 2);
      ASSERT_EQ(request.start.size(), 19u);
      EXPECT_EQ(request.start.front().first, "head_pan");
      EXPECT_EQ(request.start.back().first, "r_gripper_r_finger_joint");
      ASSERT_EQ(request.goal.size(), 14u);
      for (const auto& [joint, value] : request.goal) {
        EXPECT_TRUE(joint.rfind("left_", 0) == 0 || joint.rfind("right_", 0) == 0) << joint;
        EXPECT_TRUE(std::isfinite(value));
      }
      if (HasFailure()) return;
      ++requests;
    }
  }
  EXPECT_EQ(requests, 1800u);
}

TEST_F(SceneMbmBaxter, FirstEasyRequestValues) {
  const std::vector<std::string> requests = files("easy", "request");
  ASSERT_FALSE(requests.empty());
  const MotionPlanRequest request = load_motion_plan_request_file(requests.front());
  EXPECT_EQ(request.start[1].first, "left_s0");
  EXPECT_DOUBLE_EQ(request.start[1].second, -0.00345146);
  EXPECT_EQ(request.goal[0].first, "left_s0");
  EXPECT_DOUBLE_EQ(request.goal[0].second, -1.453073767345553);
  EXPECT_EQ(request.goal[13].first, "right_w2");
  EXPECT_DOUBLE_EQ(request.goal[13].second, -0.2965081589642808);
}

// ---------------------------------------------------------------------------------------
// Hand-written MoveIt scenes

const char* kMoveitScene = R"(name: handwritten
robot_model_name: medarm
fixed_frame_transforms:
  - header: {frame_id: base}
    child_frame_id: table_frame
    transform:
      translation: [1, 0, 0]
      rotation: [0, 0, 0.7071067811865476, 0.7071067811865476]
  - child_frame_id: world
    transform: {translation: {x: 0, y: 0, z: 0.5}, rotation: {x: 0, y: 0, z: 0, w: 1}}
allowed_collision_matrix:
  entry_names: [a, b, c]
  entry_values:
    - [false, true, false]
    - [false, false, false]
    - {enabled: [false, false, false]}
world:
  collision_objects:
    - id: on_table
      header: {frame_id: table_frame}
      pose: {position: [0.5, 0, 0], orientation: [0, 0, 0, 1]}
      primitives:
        - type: box
          dimensions: [0.1, 0.2, 0.3]
      primitive_poses:
        - position: [0, 0, 0.2]
          orientation: [0.7071067811865476, 0, 0, 0.7071067811865476]
    - id: in_world
      header: {frame_id: world}
      primitives: [{type: sphere, dimensions: [0.05]}, {type: 3, dimensions: [0.14, 0.03]}]
      primitive_poses:
        - {position: {x: 1, y: 2, z: 3}}
        - {position: [0, 0, 0], orientation: {x: 0, y: 0, z: 0, w: 1.0004}}
    - id: in_base
      header: {frame_id: base}
      meshes:
        - vertices: [{x: 0, y: 0, z: 0}, [1, 0, 0], {x: 0, y: 1, z: 0}]
          triangles: [{vertex_indices: [0, 1, 2]}, [2, 1, 0]]
      mesh_poses: [{position: [0, 0, 1]}]
    - id: no_header
      primitives: [{type: BOX, dimensions: [1, 1, 1]}]
      primitive_poses: [{position: [0, 0, 0]}]
)";

TEST(SceneMoveit, FramesPosesShapesAndMatrix) {
  TempDir dir;
  const std::string path = dir.write("scene.yaml", kMoveitScene);
  const Scene scene = load_moveit_scene_file(path);
  EXPECT_EQ(scene.name, "handwritten");
  EXPECT_EQ(scene.source, path);
  ASSERT_EQ(scene.objects.size(), 4u);

  const SceneObject* on_table = scene.find("on_table");
  ASSERT_NE(on_table, nullptr);
  ASSERT_EQ(on_table->shapes.size(), 1u);
  const SceneShape& box = on_table->shapes[0];
  EXPECT_EQ(box.type, GeometryType::Box);
  EXPECT_EQ(box.box_size, Eigen::Vector3d(0.1, 0.2, 0.3));
  // table_frame = base * Trans(1, 0, 0) Rz(90); world = table_frame * Trans(0.5, 0, 0) *
  // Trans(0, 0, 0.2) Rx(90).
  Eigen::Matrix3d RzRx;
  RzRx << 0, 0, 1, 1, 0, 0, 0, 1, 0;
  expect_pose(box.pose, {1.0, 0.5, 0.2}, RzRx);

  const SceneObject* in_world = scene.find("in_world");
  ASSERT_NE(in_world, nullptr);
  ASSERT_EQ(in_world->shapes.size(), 2u);
  EXPECT_EQ(in_world->shapes[0].type, GeometryType::Sphere);
  EXPECT_EQ(in_world->shapes[0].radius, 0.05);
  expect_pose(in_world->shapes[0].pose, {1, 2, 3.5}, Eigen::Matrix3d::Identity());
  const SceneShape& cylinder = in_world->shapes[1];
  EXPECT_EQ(cylinder.type, GeometryType::Cylinder);
  EXPECT_EQ(cylinder.length, 0.14);
  EXPECT_EQ(cylinder.radius, 0.03);
  expect_pose(cylinder.pose, {0, 0, 0.5}, Eigen::Matrix3d::Identity());

  const SceneObject* in_base = scene.find("in_base");
  ASSERT_NE(in_base, nullptr);
  ASSERT_EQ(in_base->shapes.size(), 1u);
  const SceneShape& mesh = in_base->shapes[0];
  EXPECT_EQ(mesh.type, GeometryType::Mesh);
  ASSERT_NE(mesh.mesh, nullptr);
  ASSERT_EQ(mesh.mesh->vertices.size(), 3u);
  EXPECT_EQ(mesh.mesh->vertices[1], Eigen::Vector3d(1, 0, 0));
  ASSERT_EQ(mesh.mesh->triangles.size(), 2u);
  EXPECT_EQ(mesh.mesh->triangles[1], (std::array<int, 3>{2, 1, 0}));
  expect_pose(mesh.pose, {0, 0, 1}, Eigen::Matrix3d::Identity());

  const SceneObject* no_header = scene.find("no_header");
  ASSERT_NE(no_header, nullptr);
  EXPECT_EQ(no_header->shapes[0].type, GeometryType::Box);

  EXPECT_EQ(scene.allowed.size(), 1u);
  EXPECT_TRUE(scene.allowed.allowed("a", "b"));
  EXPECT_TRUE(scene.allowed.allowed("b", "a"));
  EXPECT_FALSE(scene.allowed.allowed("a", "c"));
}

TEST(SceneMoveit, NearUnitQuaternionIsNormalised) {
  TempDir dir;
  const Scene scene = load_moveit_scene_file(dir.write("scene.yaml", kMoveitScene));
  const Eigen::Matrix3d R = scene.find("in_world")->shapes[1].pose.linear();
  EXPECT_LT((R.transpose() * R - Eigen::Matrix3d::Identity()).norm(), 1e-14);
  EXPECT_NEAR(R.determinant(), 1.0, 1e-14);
}

TEST(SceneMoveit, LoadSceneFileDetectsMoveit) {
  TempDir dir;
  const Scene scene = load_scene_file(dir.write("scene.yaml", kMoveitScene));
  EXPECT_EQ(scene.objects.size(), 4u);
  const Scene only_robot = load_scene_file(dir.write("robot_only.yaml", "robot_model_name: x\n"));
  EXPECT_TRUE(only_robot.objects.empty());
  EXPECT_EQ(only_robot.allowed.size(), 0u);
}

TEST(SceneMoveit, PlanningFrameArgument) {
  TempDir dir;
  const std::string text =
      "world:\n"
      "  collision_objects:\n"
      "    - id: thing\n"
      "      header: {frame_id: base}\n"
      "      primitives: [{type: sphere, dimensions: [0.1]}]\n"
      "      primitive_poses: [{position: [0, 0, 1]}]\n";
  const std::string path = dir.write("scene.yaml", text);
  const std::string msg = error_message_of([&] { load_moveit_scene_file(path); });
  EXPECT_TRUE(has_file_line(msg, "scene.yaml")) << msg;
  EXPECT_TRUE(contains(msg, "'base'")) << msg;
  EXPECT_EQ(load_moveit_scene_file(path, "base").objects.size(), 1u);
  EXPECT_EQ(load_scene_file(path, "base").objects.size(), 1u);

  const std::string with_header = dir.write("header.yaml", kMoveitScene);
  EXPECT_NO_THROW(load_moveit_scene_file(with_header, "base"));
  const std::string mismatch =
      error_message_of([&] { load_moveit_scene_file(with_header, "torso"); });
  EXPECT_TRUE(contains(mismatch, "header.yaml:4:")) << mismatch;
  EXPECT_TRUE(contains(mismatch, "torso")) << mismatch;
}

// ---------------------------------------------------------------------------------------
// Compact scenes and STL

TEST(SceneCompact, EveryShapeKind) {
  TempDir dir;
  const std::vector<Triangle> tet = tetrahedron();
  dir.write("meshes/part.stl", binary_stl(tet));
  dir.write("meshes/part_ascii.stl", ascii_stl(tet));
  const std::string path = dir.write("scenes/bench.yaml", R"(name: bench
frame: world
objects:
  - {id: table, box: [1.2, 0.8, 0.04], xyz: [0.6, 0, -0.02]}
  - {id: vial, cylinder: {radius: 0.015, length: 0.06}, xyz: [0.5, 0.1, 0.03], rpy: [0, 1.5707963267948966, 0]}
  - {id: ball, sphere: 0.03, xyz: [0.4, -0.1, 0.05]}
  - {id: ball2, sphere: {radius: 0.02}, rpy_deg: [10, 90, -30]}
  - {id: pill, capsule: {radius: 0.01, length: 0.05}}
  - {id: part, mesh: ../meshes/part.stl, scale: [0.001, 0.002, 0.003], xyz: [0.1, 0.2, 0.3], rpy: [0.1, 0.2, 0.3]}
  - {id: part_ascii, mesh: ../meshes/part_ascii.stl, scale: 2}
  - id: rack
    xyz: [1, 0, 0]
    rpy_deg: [0, 0, 90]
    shapes:
      - {box: [0.1, 0.2, 0.3], xyz: [0.5, 0, 0]}
      - {cylinder: {radius: 0.05, length: 0.4}, xyz: [0, 0, 0.2], rpy: [0.5, 0, 0]}
allowed: [[table, base], [vial, left_tool]]
)");
  const Scene scene = load_compact_scene_file(path);
  EXPECT_EQ(scene.name, "bench");
  EXPECT_EQ(scene.source, path);
  ASSERT_EQ(scene.objects.size(), 8u);

  const SceneShape& table = scene.find("table")->shapes.at(0);
  EXPECT_EQ(table.type, GeometryType::Box);
  EXPECT_EQ(table.box_size, Eigen::Vector3d(1.2, 0.8, 0.04));
  expect_pose(table.pose, {0.6, 0, -0.02}, Eigen::Matrix3d::Identity());

  const SceneShape& vial = scene.find("vial")->shapes.at(0);
  EXPECT_EQ(vial.type, GeometryType::Cylinder);
  EXPECT_EQ(vial.radius, 0.015);
  EXPECT_EQ(vial.length, 0.06);
  expect_pose(vial.pose, {0.5, 0.1, 0.03}, rpy_to_matrix({0, M_PI / 2, 0}));

  const SceneShape& ball = scene.find("ball")->shapes.at(0);
  EXPECT_EQ(ball.type, GeometryType::Sphere);
  EXPECT_EQ(ball.radius, 0.03);
  const SceneShape& ball2 = scene.find("ball2")->shapes.at(0);
  EXPECT_EQ(ball2.radius, 0.02);
  expect_pose(ball2.pose, Eigen::Vector3d::Zero(),
              rpy_to_matrix(Eigen::Vector3d(10, 90, -30) * M_PI / 180.0));

  const SceneShape& pill = scene.find("pill")->shapes.at(0);
  EXPECT_EQ(pill.type, GeometryType::Capsule);
  EXPECT_EQ(pill.radius, 0.01);
  EXPECT_EQ(pill.length, 0.05);

  const SceneShape& part = scene.find("part")->shapes.at(0);
  EXPECT_EQ(part.type, GeometryType::Mesh);
  ASSERT_NE(part.mesh, nullptr);
  expect_mesh_is(*part.mesh, tet, {0.001, 0.002, 0.003});
  const Eigen::Isometry3d part_pose = make_pose({0.1, 0.2, 0.3}, {0.1, 0.2, 0.3});
  expect_pose(part.pose, part_pose.translation(), part_pose.linear());
  const SceneShape& part_ascii = scene.find("part_ascii")->shapes.at(0);
  ASSERT_NE(part_ascii.mesh, nullptr);
  expect_mesh_is(*part_ascii.mesh, tet, {2, 2, 2});

  const SceneObject* rack = scene.find("rack");
  ASSERT_NE(rack, nullptr);
  ASSERT_EQ(rack->shapes.size(), 2u);
  const Eigen::Matrix3d Rz90 = rpy_to_matrix({0, 0, M_PI / 2});
  EXPECT_EQ(rack->shapes[0].type, GeometryType::Box);
  expect_pose(rack->shapes[0].pose, {1, 0.5, 0}, Rz90);
  EXPECT_EQ(rack->shapes[1].type, GeometryType::Cylinder);
  expect_pose(rack->shapes[1].pose, {1, 0, 0.2}, Rz90 * rpy_to_matrix({0.5, 0, 0}));

  EXPECT_EQ(scene.allowed.size(), 2u);
  EXPECT_TRUE(scene.allowed.allowed("base", "table"));
  EXPECT_TRUE(scene.allowed.allowed("vial", "left_tool"));
  EXPECT_FALSE(scene.allowed.allowed("vial", "table"));

  const Scene detected = load_scene_file(path);
  EXPECT_EQ(detected.objects.size(), 8u);
}

TEST(SceneCompact, AbsoluteMeshPath) {
  TempDir dir;
  const std::string stl = dir.write("abs.stl", binary_stl(tetrahedron()));
  const std::string path =
      dir.write("sub/scene.yaml", "objects:\n  - {id: m, mesh: '" + stl + "'}\n");
  const Scene scene = load_compact_scene_file(path);
  expect_mesh_is(*scene.objects.at(0).shapes.at(0).mesh, tetrahedron(), Eigen::Vector3d::Ones());
}

TEST(SceneAllowedCollisions, SymmetricAndMerged) {
  AllowedCollisions a, b;
  a.allow("x", "y");
  a.allow("y", "x");
  EXPECT_EQ(a.size(), 1u);
  EXPECT_TRUE(a.allowed("y", "x"));
  EXPECT_FALSE(a.allowed("x", "z"));
  b.allow("z", "x");
  a.merge(b);
  EXPECT_EQ(a.size(), 2u);
  EXPECT_TRUE(a.allowed("x", "z"));
  EXPECT_EQ(*a.pairs().begin(), std::make_pair(std::string("x"), std::string("y")));
}

TEST(SceneStl, BinaryAndAsciiScaled) {
  TempDir dir;
  const std::vector<Triangle> tet = tetrahedron();
  const Eigen::Vector3d scale(0.5, 2, 3);
  expect_mesh_is(load_stl(dir.write("b.stl", binary_stl(tet)), scale), tet, scale);
  expect_mesh_is(load_stl(dir.write("a.stl", ascii_stl(tet)), scale), tet, scale);
  expect_mesh_is(load_stl(dir.write("default.stl", ascii_stl(tet))), tet, Eigen::Vector3d::Ones());
}

TEST(SceneStl, BinaryWithSolidHeaderIsBinary) {
  TempDir dir;
  const std::vector<Triangle> tet = tetrahedron();
  const std::string path = dir.write("solid.stl", binary_stl(tet, "solid exported by a CAD tool"));
  expect_mesh_is(load_stl(path), tet, Eigen::Vector3d::Ones());
}

TEST(SceneStl, AsciiWithTwoSolidsAndCrLf) {
  TempDir dir;
  const std::vector<Triangle> tet = tetrahedron();
  std::string text = ascii_stl({tet[0], tet[1]}) + ascii_stl({tet[2], tet[3]});
  std::string crlf;
  for (char c : text) crlf += c == '\n' ? std::string("\r\n") : std::string(1, c);
  expect_mesh_is(load_stl(dir.write("two.stl", crlf)), tet, Eigen::Vector3d::Ones());
}

struct StlCase {
  const char* label;
  std::string bytes;
  std::vector<std::string> needles;
};

void PrintTo(const StlCase& c, std::ostream* os) {
  *os << c.label;
}

std::vector<StlCase> stl_cases() {
  const std::vector<Triangle> tet = tetrahedron();
  const std::string binary = binary_stl(tet);
  std::vector<Triangle> bad = tet;
  bad[2][1].y() = std::nanf("");
  const std::string ascii = ascii_stl(tet);
  std::string ascii_nan = ascii;
  ascii_nan.replace(ascii_nan.find("vertex 0 1 0"), 12, "vertex 0 nan 0");
  std::string ascii_word = ascii;
  ascii_word.replace(ascii_word.find("endloop"), 7, "endlop");
  return {
      {"BinaryTruncated", binary.substr(0, binary.size() - 7), {"truncated", "4 triangles"}},
      {"HeaderOnly", binary.substr(0, 40), {"truncated", "84"}},
      {"BinaryNoTriangles", binary_stl({}), {"no triangles"}},
      {"BinaryNaN", binary_stl(bad), {"triangle 2", "non-finite"}},
      {"AsciiNoTriangles", "solid empty\nendsolid empty\n", {"no triangles"}},
      {"AsciiTruncated", ascii.substr(0, ascii.size() / 2), {"truncated"}},
      {"AsciiNoEndsolid", ascii.substr(0, ascii.find("endsolid")), {"endsolid"}},
      {"AsciiNaN", ascii_nan, {":5:", "nan"}},
      {"AsciiBadKeyword", ascii_word, {":7:", "endloop", "endlop"}},
  };
}

class SceneStlError : public ::testing::TestWithParam<StlCase> {};

TEST_P(SceneStlError, NamesFileAndProblem) {
  TempDir dir;
  const std::string path = dir.write("mesh.stl", GetParam().bytes);
  const std::string msg = error_message_of([&] { load_stl(path); });
  EXPECT_TRUE(contains(msg, path)) << msg;
  for (const std::string& needle : GetParam().needles)
    EXPECT_TRUE(contains(msg, needle)) << "'" << needle << "' not in: " << msg;
}

INSTANTIATE_TEST_SUITE_P(Scene, SceneStlError, ::testing::ValuesIn(stl_cases()),
                         [](const auto& info) { return std::string(info.param.label); });

TEST(SceneStl, MissingFileAndBadScale) {
  const std::string msg = error_message_of([] { load_stl("/nonexistent/part.stl"); });
  EXPECT_TRUE(contains(msg, "/nonexistent/part.stl")) << msg;
  TempDir dir;
  const std::string path = dir.write("b.stl", binary_stl(tetrahedron()));
  const std::string scale = error_message_of(
      [&] { load_stl(path, Eigen::Vector3d(1, std::numeric_limits<double>::infinity(), 1)); });
  EXPECT_TRUE(contains(scale, "scale")) << scale;
}

// ---------------------------------------------------------------------------------------
// Error messages: "FILE:LINE: ..." at the marked line, naming the object and field.

enum class Loader { Moveit, Compact, Any, Request };

struct ErrorCase {
  const char* label;
  Loader loader;
  std::string text;
  std::vector<std::string> needles;
};

void PrintTo(const ErrorCase& c, std::ostream* os) {
  *os << c.label;
}

std::string one_object(const std::string& body) {
  return "world:\n  collision_objects:\n    - id: thing\n" + body;
}

const char* kSpherePose = "      primitive_poses: [{position: [0, 0, 0]}]\n";

std::vector<ErrorCase> error_cases() {
  const std::string pose = kSpherePose;
  return {
      {"ConePrimitive",
       Loader::Moveit,
       one_object("      primitives:\n        - type: cone  # <--\n"
                  "          dimensions: [0.1, 0.2]\n" +
                  pose),
       {"'thing'", "primitives[0].type", "cone"}},
      {"CylinderDimensionCount",
       Loader::Moveit,
       one_object("      primitives:\n        - type: cylinder\n"
                  "          dimensions: [0.1, 0.2, 0.3]  # <--\n" +
                  pose),
       {"'thing'", "primitives[0].dimensions", "cylinder", "[height, radius]", "got 3"}},
      {"SphereDimensionCount",
       Loader::Moveit,
       one_object("      primitives: [{type: sphere, dimensions: [0.1, 0.2]}]  # <--\n" + pose),
       {"'thing'", "dimensions", "sphere", "[radius]"}},
      {"NegativeBoxSize",
       Loader::Moveit,
       one_object("      primitives:\n        - type: box\n"
                  "          dimensions: [0.1, -0.2, 0.3]  # <--\n" +
                  pose),
       {"'thing'", "dimensions[1]", "positive", "-0.2"}},
      {"NanDimension",
       Loader::Moveit,
       one_object("      primitives:\n        - type: sphere\n"
                  "          dimensions: [.nan]  # <--\n" +
                  pose),
       {"'thing'", "dimensions[0]", "not finite"}},
      {"TextDimension",
       Loader::Moveit,
       one_object("      primitives:\n        - type: sphere\n"
                  "          dimensions: [big]  # <--\n" +
                  pose),
       {"'thing'", "dimensions[0]", "number", "big"}},
      {"InfinitePosition",
       Loader::Moveit,
       one_object("      primitives: [{type: sphere, dimensions: [0.1]}]\n"
                  "      primitive_poses:\n        - position: [0, 0, .inf]  # <--\n"),
       {"'thing'", "primitive_poses[0].position[2]", "not finite"}},
      {"ZeroQuaternion",
       Loader::Moveit,
       one_object("      primitives: [{type: sphere, dimensions: [0.1]}]\n"
                  "      primitive_poses:\n        - position: [0, 0, 0]\n"
                  "          orientation: [0, 0, 0, 0]  # <--\n"),
       {"'thing'", "primitive_poses[0].orientation", "zero quaternion"}},
      {"NonUnitQuaternion",
       Loader::Moveit,
       one_object("      primitives: [{type: sphere, dimensions: [0.1]}]\n"
                  "      primitive_poses:\n        - position: [0, 0, 0]\n"
                  "          orientation: [0, 0, 0, 1.01]  # <--\n"),
       {"'thing'", "primitive_poses[0].orientation", "unit quaternion", "1.01"}},
      {"QuaternionCount",
       Loader::Moveit,
       one_object("      primitives: [{type: sphere, dimensions: [0.1]}]\n"
                  "      primitive_poses:\n        - position: [0, 0, 0]\n"
                  "          orientation: [0, 0, 1]  # <--\n"),
       {"'thing'", "orientation", "needs 4 values"}},
      {"ObjectPoseQuaternion",
       Loader::Moveit,
       one_object("      pose: {position: [0, 0, 0], orientation: [1, 1, 0, 0]}  # <--\n"
                  "      primitives: [{type: sphere, dimensions: [0.1]}]\n" +
                  pose),
       {"'thing'", "pose.orientation", "unit quaternion"}},
      {"PoseCountMismatch",
       Loader::Moveit,
       one_object("      primitives:\n        - {type: sphere, dimensions: [0.1]}\n"
                  "        - {type: sphere, dimensions: [0.2]}\n"
                  "      primitive_poses:\n        - position: [0, 0, 0]  # <--\n"),
       {"'thing'", "2 primitives", "1 primitive_poses"}},
      {"MissingPoses",
       Loader::Moveit,
       "world:\n  collision_objects:\n    - id: thing  # <--\n"
       "      primitives: [{type: sphere, dimensions: [0.1]}]\n",
       {"'thing'", "primitive_poses"}},
      {"UnknownFrame",
       Loader::Moveit,
       one_object("      header: {frame_id: table_frame}  # <--\n"
                  "      primitives: [{type: sphere, dimensions: [0.1]}]\n" +
                  pose),
       {"'thing'", "header.frame_id", "'table_frame'", "world"}},
      {"MissingId",
       Loader::Moveit,
       "world:\n  collision_objects:\n    - primitives: [{type: sphere, dimensions: [0.1]}]  # "
       "<--\n"
       "      primitive_poses: [{position: [0, 0, 0]}]\n",
       {"world.collision_objects[0]", "'id'"}},
      {"DuplicateId",
       Loader::Moveit,
       one_object("      primitives: [{type: sphere, dimensions: [0.1]}]\n" + pose +
                  "    - id: thing  # <--\n"
                  "      primitives: [{type: sphere, dimensions: [0.1]}]\n" +
                  pose),
       {"'thing'", "twice", ":3)"}},
      {"NoShapes",
       Loader::Moveit,
       "world:\n  collision_objects:\n    - id: thing  # <--\n      primitives: []\n",
       {"'thing'", "no primitives or meshes"}},
      {"UnsupportedOperation",
       Loader::Moveit,
       one_object("      operation: 1  # <--\n"
                  "      primitives: [{type: sphere, dimensions: [0.1]}]\n" +
                  pose),
       {"'thing'", "operation 1", "not supported"}},
      {"FixedFrameIsPlanningFrame",
       Loader::Moveit,
       "fixed_frame_transforms:\n  - header: {frame_id: base}\n"
       "    child_frame_id: base  # <--\n"
       "    transform: {translation: [0, 0, 1], rotation: [0, 0, 0, 1]}\n"
       "world: {collision_objects: []}\n",
       {"fixed_frame_transforms[0]", "'base'", "planning frame"}},
      {"MeshIndexOutOfRange",
       Loader::Moveit,
       one_object("      meshes:\n        - vertices: [[0, 0, 0], [1, 0, 0], [0, 1, 0]]\n"
                  "          triangles: [[0, 1, 3]]  # <--\n"
                  "      mesh_poses: [{position: [0, 0, 0]}]\n"),
       {"'thing'", "meshes[0].triangles[0][2]", "out of range", "3 vertices"}},
      {"MeshVertexCount",
       Loader::Moveit,
       one_object("      meshes:\n        - vertices:\n            - [0, 0, 0]\n"
                  "            - [1, 0]  # <--\n"
                  "          triangles: [[0, 1, 0]]\n"
                  "      mesh_poses: [{position: [0, 0, 0]}]\n"),
       {"'thing'", "meshes[0].vertices[1]", "needs 3 values"}},
      {"AcmRowCount",
       Loader::Moveit,
       "allowed_collision_matrix:\n  entry_names: [a, b]\n  entry_values:\n"
       "    - [false, true]  # <--\n",
       {"allowed_collision_matrix", "1 rows", "2 entry_names"}},
      {"AcmRowLength",
       Loader::Moveit,
       "allowed_collision_matrix:\n  entry_names: [a, b]\n  entry_values:\n"
       "    - [false, true]\n    - [true]  # <--\n",
       {"allowed_collision_matrix.entry_values[1]", "(b)", "1 values"}},
      {"AcmValue",
       Loader::Moveit,
       "allowed_collision_matrix:\n  entry_names: [a, b]\n  entry_values:\n"
       "    - [false, maybe]  # <--\n    - [true, false]\n",
       {"entry_values[0][1]", "true or false"}},
      {"AcmMissingValues",
       Loader::Moveit,
       "allowed_collision_matrix:\n  entry_names: [a, b]  # <--\n",
       {"allowed_collision_matrix", "no entry_values"}},
      {"FixedFrameWithoutChild",
       Loader::Moveit,
       "robot_model_name: r\nfixed_frame_transforms:\n"
       "  - transform: {translation: [0, 0, 0], rotation: [0, 0, 0, 1]}  # <--\n",
       {"fixed_frame_transforms[0]", "child_frame_id"}},
      {"FixedFrameRotation",
       Loader::Moveit,
       "robot_model_name: r\nfixed_frame_transforms:\n  - child_frame_id: f\n"
       "    transform: {translation: [0, 0, 0], rotation: [0, 0, 0, 3]}  # <--\n",
       {"fixed_frame_transforms[0].transform.rotation", "unit quaternion"}},
      {"YamlSyntax",
       Loader::Moveit,
       "world:\n  collision_objects: [{id: a\n",
       {":3: invalid YAML"}},

      {"CompactUnknownKey",
       Loader::Compact,
       "objects:\n  - id: table\n    box: [1, 1, 1]\n    colour: red  # <--\n",
       {"'table'", "unknown key 'colour'"}},
      {"CompactUnknownShapeKey",
       Loader::Compact,
       "objects:\n  - id: rack\n    shapes:\n      - {box: [1, 1, 1], size: 2}  # <--\n",
       {"'rack'", "shapes[0]", "unknown key 'size'"}},
      {"CompactGeometryWithShapes",
       Loader::Compact,
       "objects:\n  - id: rack\n    sphere: 0.1  # <--\n    shapes: [{box: [1, 1, 1]}]\n",
       {"'rack'", "'sphere'"}},
      {"CompactTwoGeometries",
       Loader::Compact,
       "objects:\n  - id: ball\n    box: [1, 1, 1]\n    sphere: 0.1  # <--\n",
       {"'ball'", "box", "sphere"}},
      {"CompactNoGeometry",
       Loader::Compact,
       "objects:\n  - id: ghost  # <--\n    xyz: [0, 0, 0]\n",
       {"'ghost'", "box, cylinder, sphere, capsule, mesh"}},
      {"CompactNegativeRadius",
       Loader::Compact,
       "objects:\n  - id: vial\n    cylinder: {radius: -0.1, length: 0.2}  # <--\n",
       {"'vial'", "cylinder.radius", "positive"}},
      {"CompactMissingLength",
       Loader::Compact,
       "objects:\n  - id: pill\n    capsule: {radius: 0.1}  # <--\n",
       {"'pill'", "capsule", "'length'"}},
      {"CompactUnknownCylinderKey",
       Loader::Compact,
       "objects:\n  - id: vial\n    cylinder: {radius: 0.1, height: 0.2}  # <--\n",
       {"'vial'", "unknown key 'height'"}},
      {"CompactBoxCount",
       Loader::Compact,
       "objects:\n  - id: table\n    box: [1, 1]  # <--\n",
       {"'table'", "box", "needs 3 values"}},
      {"CompactRpyCount",
       Loader::Compact,
       "objects:\n  - id: table\n    box: [1, 1, 1]\n    rpy: [0, 0]  # <--\n",
       {"'table'", "rpy", "needs 3 values"}},
      {"CompactRpyAndDegrees",
       Loader::Compact,
       "objects:\n  - id: table\n    box: [1, 1, 1]\n    rpy: [0, 0, 0]\n"
       "    rpy_deg: [0, 0, 90]  # <--\n",
       {"'table'", "rpy_deg"}},
      {"CompactNanXyz",
       Loader::Compact,
       "objects:\n  - id: table\n    box: [1, 1, 1]\n    xyz: [0, .nan, 0]  # <--\n",
       {"'table'", "xyz[1]", "not finite"}},
      {"CompactMissingMesh",
       Loader::Compact,
       "objects:\n  - id: part\n    mesh: nope.stl  # <--\n",
       {"'part'", "nope.stl"}},
      {"CompactScaleWithoutMesh",
       Loader::Compact,
       "objects:\n  - id: table\n    box: [1, 1, 1]\n    scale: 2  # <--\n",
       {"'table'", "scale"}},
      {"CompactAllowedTriple",
       Loader::Compact,
       "objects:\n  - {id: table, box: [1, 1, 1]}\nallowed:\n  - [a, b, c]  # <--\n",
       {"allowed[0]", "pair"}},
      {"CompactDuplicateId",
       Loader::Compact,
       "objects:\n  - {id: table, box: [1, 1, 1]}\n  - {id: table, box: [1, 1, 1]}  # <--\n",
       {"'table'", "twice"}},
      {"CompactUnknownTopLevelKey",
       Loader::Compact,
       "objects: []\nobstacles: []  # <--\n",
       {"unknown key 'obstacles'"}},

      {"NeitherFormat", Loader::Any, "things: []\n", {"not a scene file", "objects"}},
      {"NotAMapping", Loader::Any, "- a\n- b\n", {"mapping"}},

      {"RequestSizeMismatch",
       Loader::Request,
       "start_state:\n  joint_state:\n    name: [a, b]\n    position: [1]  # <--\n",
       {"start_state.joint_state", "2 names", "1 positions"}},
      {"RequestNanStart",
       Loader::Request,
       "start_state:\n  joint_state:\n    name: [a, b]\n    position: [1, .nan]  # <--\n",
       {"start_state.joint_state.position[1]", "(b)", "not finite"}},
      {"RequestDuplicateStartJoint",
       Loader::Request,
       "start_state:\n  joint_state:\n    name: [a, a]  # <--\n    position: [1, 2]\n",
       {"'a'", "twice"}},
      {"RequestGoalWithoutName",
       Loader::Request,
       "goal_constraints:\n  - joint_constraints:\n      - {joint_name: a, position: 1}\n"
       "      - {position: 2}  # <--\n",
       {"goal_constraints[0].joint_constraints[1]", "'joint_name'"}},
      {"RequestGoalWithoutPosition",
       Loader::Request,
       "goal_constraints:\n  - joint_constraints:\n      - {joint_name: a}  # <--\n",
       {"goal_constraints[0].joint_constraints[0]", "(a)", "'position'"}},
      {"RequestGoalNan",
       Loader::Request,
       "goal_constraints:\n  - joint_constraints:\n      - joint_name: a\n"
       "        position: .inf  # <--\n",
       {"joint_constraints[0].position", "(a)", "not finite"}},
      {"RequestDuplicateGoalJoint",
       Loader::Request,
       "goal_constraints:\n  - joint_constraints:\n      - {joint_name: a, position: 1}\n"
       "      - {joint_name: a, position: 2}  # <--\n",
       {"'a'", "twice"}},
      {"RequestPoseGoal",
       Loader::Request,
       "goal_constraints:\n  - position_constraints:\n      - {link_name: tool}  # <--\n",
       {"position_constraints", "joint goals"}},
      {"RequestAttempts",
       Loader::Request,
       "num_planning_attempts: 2.5  # <--\n",
       {"num_planning_attempts", "integer"}},
      {"RequestNegativeTime",
       Loader::Request,
       "allowed_planning_time: -1  # <--\n",
       {"allowed_planning_time", "negative"}},
      {"RequestSyntax", Loader::Request, "group_name: [both_arms\n", {":2: invalid YAML"}},
  };
}

class SceneLoaderError : public ::testing::TestWithParam<ErrorCase> {};

TEST_P(SceneLoaderError, NamesFileLineAndField) {
  const ErrorCase& c = GetParam();
  TempDir dir;
  const std::string path = dir.write("bad.yaml", c.text);
  const std::string msg = error_message_of([&] {
    switch (c.loader) {
      case Loader::Moveit: load_moveit_scene_file(path); break;
      case Loader::Compact: load_compact_scene_file(path); break;
      case Loader::Any: load_scene_file(path); break;
      case Loader::Request: load_motion_plan_request_file(path); break;
    }
  });
  EXPECT_FALSE(contains(msg, "<no exception>")) << c.text;
  EXPECT_FALSE(contains(msg, "<not a trajcal::Error")) << msg;
  EXPECT_EQ(msg.rfind(path, 0), 0u) << msg;
  const int line = marked_line(c.text);
  if (line > 0) {
    EXPECT_EQ(msg.rfind(path + ":" + std::to_string(line) + ": ", 0), 0u)
        << "expected line " << line << ": " << msg;
  }
  for (const std::string& needle : c.needles)
    EXPECT_TRUE(contains(msg, needle)) << "'" << needle << "' not in: " << msg;
  if (c.loader == Loader::Moveit || c.loader == Loader::Compact) {
    const std::string any = error_message_of([&] { load_scene_file(path); });
    if (!contains(any, "not a scene file")) {
      EXPECT_EQ(any, msg);
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Scene, SceneLoaderError, ::testing::ValuesIn(error_cases()),
                         [](const auto& info) { return std::string(info.param.label); });

TEST(SceneLoaderErrors, MissingFilesAreNamed) {
  for (const auto& load : std::vector<std::function<void(const std::string&)>>{
           [](const std::string& p) { load_scene_file(p); },
           [](const std::string& p) { load_moveit_scene_file(p); },
           [](const std::string& p) { load_compact_scene_file(p); },
           [](const std::string& p) { load_motion_plan_request_file(p); }}) {
    const std::string msg = error_message_of([&] { load("/nonexistent/scene.yaml"); });
    EXPECT_EQ(msg.rfind("/nonexistent/scene.yaml: ", 0), 0u) << msg;
    TempDir dir;
    const std::string folder = dir.path().string();
    const std::string not_file = error_message_of([&] { load(folder); });
    EXPECT_EQ(not_file.rfind(folder + ": ", 0), 0u) << not_file;
  }
}

TEST(SceneLoaderErrors, StlErrorInSceneNamesBothFiles) {
  TempDir dir;
  dir.write("empty.stl", binary_stl({}));
  const std::string path = dir.write("scene.yaml", "objects:\n  - id: part\n    mesh: empty.stl\n");
  const std::string msg = error_message_of([&] { load_compact_scene_file(path); });
  EXPECT_EQ(msg.rfind(path + ":3: ", 0), 0u) << msg;
  EXPECT_TRUE(contains(msg, "'part'")) << msg;
  EXPECT_TRUE(contains(msg, "empty.stl: STL file has no triangles")) << msg;
}

}  // namespace
}  // namespace trajcal::test
