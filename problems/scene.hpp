#pragma once
// Planning scenes: the obstacles around a robot and the pairs allowed to touch, read from
// MoveIt planning-scene YAML (exactly as MotionBenchMaker writes it) or from trajcal's compact
// scene YAML; plus MoveIt motion-plan requests (start state, joint goals).
//
// Everything is expressed in the planning frame (the robot's root link). SI units.
//
// MoveIt planning scene (moveit_msgs/PlanningScene as YAML), the parts we read:
//   name: ...
//   fixed_frame_transforms: [{child_frame_id: world, transform: {translation: [x,y,z],
//                             rotation: [x,y,z,w]}}, ...]   (frames objects may refer to)
//   allowed_collision_matrix: {entry_names: [...], entry_values: [[bool...], ...]}
//   world: {collision_objects: [{id, header: {frame_id}, pose (optional object pose),
//           primitives: [{type: box|sphere|cylinder, dimensions: [...]}], primitive_poses,
//           meshes: [{vertices: [{x,y,z} or [x,y,z]], triangles: [{vertex_indices: [i,j,k]}
//           or [i,j,k]]}], mesh_poses}]}
//   MoveIt dimensions: box [x, y, z] full edges; sphere [radius]; cylinder [height, radius]
//   (axis = local z, centred). Poses: {position: [x,y,z], orientation: [x,y,z,w]} (lists or
//   {x: .., y: ..} maps both accepted). A pose without orientation is the identity rotation.
//
// Compact scene YAML (trajcal's own, for the bundled examples):
//   frame: world                      # optional, informative
//   objects:
//     - {id: table, box: [1.2, 0.8, 0.04], xyz: [0.6, 0, -0.02], rpy: [0, 0, 0]}
//     - {id: vial, cylinder: {radius: 0.015, length: 0.06}, xyz: [...]}
//     - {id: ball, sphere: 0.03, xyz: [...]}
//     - {id: part, mesh: part.stl, scale: [0.001, 0.001, 0.001], xyz: [...], rpy: [...]}
//     - {id: rack, shapes: [{box: [...], xyz: [...]}, {cylinder: {...}, xyz: [...]}]}
//   allowed: [[table, base], [vial, left_tool]]  # pairs (object or link names) never checked
//   (rpy in rad; `rpy_deg: [...]` in degrees is also accepted; mesh paths are relative to the
//   YAML file; STL binary and ASCII are read.)
//
// Errors: trajcal::Error with "FILE:LINE: what" (yaml-cpp marks), naming the field.
#include <Eigen/Geometry>
#include <array>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "problems/model.hpp"

namespace trajcal {

struct TriangleMesh {
  std::vector<Eigen::Vector3d> vertices;      // m, in the shape frame (scale applied)
  std::vector<std::array<int, 3>> triangles;  // indices into vertices
};

// Reads binary or ASCII STL; scale is applied to the vertices. Throws trajcal::Error naming
// the file (missing, truncated, no triangles, non-finite values).
TriangleMesh load_stl(const std::string& path,
                      const Eigen::Vector3d& scale = Eigen::Vector3d::Ones());

struct SceneShape {
  GeometryType type = GeometryType::Box;                   // Sphere, Box, Cylinder, Capsule or Mesh
  Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();  // planning frame -> shape frame
  double radius = 0.0;                                     // sphere, cylinder, capsule [m]
  double length = 0.0;                                     // cylinder, capsule (local z) [m]
  Eigen::Vector3d box_size = Eigen::Vector3d::Zero();      // full edge lengths [m]
  std::shared_ptr<const TriangleMesh> mesh;                // type == Mesh
};

struct SceneObject {
  std::string id;
  std::vector<SceneShape> shapes;
};

// Symmetric set of name pairs (robot links and/or scene object ids) that are never checked.
class AllowedCollisions {
 public:
  void allow(const std::string& a, const std::string& b);
  bool allowed(const std::string& a, const std::string& b) const;
  size_t size() const { return pairs_.size(); }
  const std::set<std::pair<std::string, std::string>>& pairs() const { return pairs_; }
  void merge(const AllowedCollisions& other);

 private:
  std::set<std::pair<std::string, std::string>> pairs_;  // stored with first <= second
};

struct Scene {
  std::string name;
  std::string source;  // file it was read from
  std::vector<SceneObject> objects;
  AllowedCollisions allowed;

  const SceneObject* find(const std::string& id) const;
};

// Detects the format: a document with `world` or `allowed_collision_matrix` or
// `robot_model_name` is a MoveIt planning scene, one with `objects` a compact scene.
// An object's header.frame_id may be empty, "world", `planning_frame` (when given), the
// header.frame_id of the fixed_frame_transforms (the planning frame by definition), or one of
// their child_frame_ids; anything else is an error.
Scene load_scene_file(const std::string& path, const std::string& planning_frame = "");
Scene load_moveit_scene_file(const std::string& path, const std::string& planning_frame = "");
Scene load_compact_scene_file(const std::string& path);

// MoveIt motion-plan request (moveit_msgs/MotionPlanRequest as YAML), the parts we read.
struct MotionPlanRequest {
  std::string source;
  std::string group_name;
  std::string planner_id;
  double allowed_planning_time = 0.0;  // s, 0 when absent
  int num_planning_attempts = 0;
  // start_state.joint_state: name -> position (rad / m), in file order.
  std::vector<std::pair<std::string, double>> start;
  // goal_constraints[0].joint_constraints: joint_name -> position, in file order.
  std::vector<std::pair<std::string, double>> goal;
};

MotionPlanRequest load_motion_plan_request_file(const std::string& path);

}  // namespace trajcal
