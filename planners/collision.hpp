#pragma once
// Collision checking of a robot against a planning scene and itself, with FCL.
//
// CollisionModel (immutable, shared between threads) holds the robot's collision geometry
// from the URDF <collision> elements, grouped into rigid bodies (links joined by fixed joints
// form one body and are never checked against each other), the scene's obstacles, and the
// pairs that are never checked: the SRDF's disabled collisions, the scene's allowed collision
// matrix, and same-body pairs. CollisionChecker (one per thread) owns the scratch space.
//
// A check runs: FK over the bodies only (one sincos and one 3x3 product per actuated joint);
// world pairs culled body-by-body with each body's bounding sphere against each obstacle's
// axis-aligned box (the environment's broadphase: a flat array, fastest for the tens of
// obstacles of a scene); self pairs culled by bounding spheres; then the exact narrow phase:
// closed form for sphere / capsule robot shapes against spheres, boxes, cylinders and
// capsules (the cases of sphere-approximated robots such as baxter_spherized), FCL's
// narrow phase (fcl::collide / fcl::distance on the two shapes) for every other pair.
// Collision means the shapes overlap or touch (distance <= 0), as in FCL.
//
// Padding inflates every robot shape by a distance (m): the conservative motion check of
// planners/motion_check.hpp uses it to cover the motion between two checked states.
#include <Eigen/Geometry>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "problems/model.hpp"
#include "problems/scene.hpp"
#include "problems/srdf.hpp"

namespace fcl {
template <typename S>
class CollisionGeometry;
template <typename S>
class CollisionObject;
}  // namespace fcl

namespace trajcal {

struct CollisionModelOptions {
  bool self_collision = true;
  // Extra robot link pairs never checked (besides the SRDF and the scene's matrix).
  AllowedCollisions allowed;
};

class CollisionModel {
 public:
  struct Body {
    int parent = -1;  // body index, -1 for the root body
    // parent body frame -> body frame = fixed * joint motion(q)
    Eigen::Matrix3d fixed_R = Eigen::Matrix3d::Identity();
    Eigen::Vector3d fixed_p = Eigen::Vector3d::Zero();
    int motion = -1;  // index into Model::motions(), -1 for the root
    // The joint motion with `fixed` folded in: parent body -> body =
    //   R = cos(v) A + sin(v) B + C, p = p0 (+ v axis for prismatic), v = scale q[q_index] + offset
    Eigen::Matrix3d A = Eigen::Matrix3d::Zero(), B = Eigen::Matrix3d::Zero(),
                    C = Eigen::Matrix3d::Identity();
    Eigen::Vector3d p0 = Eigen::Vector3d::Zero(), axis = Eigen::Vector3d::Zero();
    bool prismatic = false;
    int q_index = -1;
    double q_scale = 1.0, q_offset = 0.0;
    std::vector<int> links;
    Eigen::Vector3d bound_center = Eigen::Vector3d::Zero();  // bounding sphere of the shapes
    double bound_radius = -1.0;                              // < 0: no shapes
    std::vector<int> shapes;
    std::vector<int> clusters;  // the shapes grouped by link
    std::string name;           // first link
  };
  struct Cluster {  // the shapes of one link, with their bounding sphere in the body frame
    int body = -1;
    Eigen::Vector3d center = Eigen::Vector3d::Zero();
    double radius = 0.0;
    std::vector<int> shapes;
  };
  struct RobotShape {
    GeometryType type = GeometryType::Sphere;
    int body = -1, link = -1;
    Eigen::Isometry3d offset = Eigen::Isometry3d::Identity();  // body frame -> shape frame
    double radius = 0.0, half_length = 0.0;
    Eigen::Vector3d half_extents = Eigen::Vector3d::Zero();
    double bound_radius = 0.0;  // about the shape frame origin
    std::shared_ptr<fcl::CollisionGeometry<double>> geometry;
    std::vector<std::uint8_t> world_mask;  // 1: check against world shape i
  };
  struct WorldShape {
    GeometryType type = GeometryType::Box;
    int object = -1;
    Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();
    Eigen::Isometry3d inverse = Eigen::Isometry3d::Identity();
    double radius = 0.0, half_length = 0.0;
    Eigen::Vector3d half_extents = Eigen::Vector3d::Zero();
    Eigen::Vector3d aabb_min, aabb_max;
    std::shared_ptr<fcl::CollisionGeometry<double>> geometry;
    std::shared_ptr<fcl::CollisionObject<double>> object_fcl;  // static, posed
  };
  struct SelfPair {
    int a, b;  // robot shape indices
  };
  // Runs of self_pairs() between the same two clusters, and runs of those between the same
  // two bodies: the checker culls body pair, then cluster pair, then shape pair.
  struct ClusterPair {
    int a, b;        // clusters
    int begin, end;  // range in self_pairs()
  };
  struct BodyPair {
    int a, b;        // bodies
    int begin, end;  // range in cluster_pairs()
  };

  // Throws trajcal::Error for geometry it cannot use (a mesh file that is missing or not STL,
  // non-positive sizes), naming the link or object.
  CollisionModel(std::shared_ptr<const Model> model, const Srdf* srdf, const Scene& scene,
                 const CollisionModelOptions& options = {});

  const Model& model() const { return *model_; }
  std::shared_ptr<const Model> model_ptr() const { return model_; }
  const Scene& scene() const { return scene_; }
  const std::vector<Body>& bodies() const { return bodies_; }
  const std::vector<RobotShape>& robot_shapes() const { return robot_shapes_; }
  const std::vector<WorldShape>& world_shapes() const { return world_shapes_; }
  const std::vector<SelfPair>& self_pairs() const { return self_pairs_; }
  const std::vector<BodyPair>& body_pairs() const { return body_pairs_; }
  const std::vector<ClusterPair>& cluster_pairs() const { return cluster_pairs_; }
  const std::vector<Cluster>& clusters() const { return clusters_; }
  // The root body never moves: its contacts with the world are found once, here. When it
  // touches an obstacle, every state is in collision (first such pair named).
  bool root_in_collision() const { return !root_pair_.first.empty(); }
  const std::pair<std::string, std::string>& root_contact() const { return root_pair_; }
  // Link pairs (by name) excluded from self-collision checking, for reports.
  const AllowedCollisions& allowed_link_pairs() const { return allowed_; }
  bool self_collision() const { return self_collision_; }
  // Rigid bound on how far any point of any robot shape moves per unit of |dq_i| (m/rad or
  // m/m): the sum of the joint-to-geometry offsets along the tree, for the conservative
  // motion check.
  const Eigen::VectorXd& lever_arms() const { return lever_arms_; }
  // Per-body bounds for the same purpose: rho(j, b) bounds the distance from body j's joint
  // axis point to any point of body b's own shapes (j an ancestor of b or b itself, else 0).
  double body_rho(int j, int b) const { return body_rho_[j * bodies_.size() + b]; }
  bool is_ancestor_body(int j, int b) const { return ancestor_[j * bodies_.size() + b] != 0; }
  std::string shape_label(int robot_shape) const;
  std::string world_label(int world_shape) const;

 private:
  std::shared_ptr<const Model> model_;
  Scene scene_;
  std::vector<Body> bodies_;
  std::vector<RobotShape> robot_shapes_;
  std::vector<WorldShape> world_shapes_;
  std::vector<SelfPair> self_pairs_;
  std::vector<BodyPair> body_pairs_;
  std::vector<ClusterPair> cluster_pairs_;
  std::vector<Cluster> clusters_;
  std::pair<std::string, std::string> root_pair_;
  AllowedCollisions allowed_;
  bool self_collision_ = true;
  Eigen::VectorXd lever_arms_;
  std::vector<double> body_rho_;
  std::vector<char> ancestor_;
};

// Links that are never checked against each other: SRDF disabled pairs, fixed-joint rigid
// bodies, plus, for robots without an SRDF, the pairs generate_disabled_collisions finds.
struct DisabledCollisionsParams {
  int samples = 2000;  // random configurations within the limits
  unsigned long rng_seed = 1;
  double always_fraction = 0.95;  // in collision in at least this fraction: "Always"
};
// MoveIt Setup Assistant's rule: adjacent links ("Adjacent"), pairs in collision in the
// default (neutral) configuration ("Default"), pairs (almost) always in collision
// ("Always") and pairs never in collision over the samples ("Never").
Srdf generate_disabled_collisions(std::shared_ptr<const Model> model,
                                  const DisabledCollisionsParams& params = {});
std::string srdf_to_xml(const Srdf& srdf);

struct CollisionCounters {
  long long states = 0;     // in_collision / clearance calls
  long long narrow = 0;     // exact pair tests (closed form or FCL)
  long long fcl_calls = 0;  // of which through FCL
  long long colliding = 0;  // in_collision calls that found a collision
};

struct Contact {
  std::string a, b;  // shape labels "link" or "object"
};

class CollisionChecker {
 public:
  explicit CollisionChecker(std::shared_ptr<const CollisionModel> model);

  // q: full model configuration (Model::q_names order). Allocation-free.
  bool in_collision(const Eigen::Ref<const Eigen::VectorXd>& q, double padding = 0.0);
  // Names the first colliding pair found (for reports); allocates only when it collides.
  bool in_collision(const Eigen::Ref<const Eigen::VectorXd>& q, Contact& contact,
                    double padding = 0.0);
  // Distances per body to the world (size bodies(); +inf when nothing to check) and per
  // body pair (size body_pairs()). Values are exact below `exact_below` (m) and otherwise
  // lower bounds from bounding spheres (cheap, and still safe for conservative advancement).
  // With `world_needed` / `pairs_needed` (sizes as above), only the entries marked non-zero are
  // computed (and only their bodies posed); the others are left as they are.
  void body_distances(const Eigen::Ref<const Eigen::VectorXd>& q, double exact_below,
                      std::vector<double>& world, std::vector<double>& pairs,
                      const std::vector<char>* world_needed = nullptr,
                      const std::vector<char>* pairs_needed = nullptr);
  // Smallest distance over all checked pairs (m); <= 0 when in collision (then the value
  // is 0 or a penetration estimate). +inf when nothing is checked.
  double clearance(const Eigen::Ref<const Eigen::VectorXd>& q);

  // Every colliding self pair, as (link, link) indices with first < second, no early exit.
  void colliding_link_pairs(const Eigen::Ref<const Eigen::VectorXd>& q,
                            std::vector<std::pair<int, int>>& links);

  const CollisionModel& model() const { return *model_; }
  std::shared_ptr<const CollisionModel> model_ptr() const { return model_; }
  const CollisionCounters& counters() const { return counters_; }
  void reset_counters() { counters_ = {}; }

 private:
  // Every body pose for q (distance queries). in_collision instead poses bodies on demand
  // (begin_state + pose_body), so a state rejected by its first pair costs one chain of FK.
  void update(const Eigen::Ref<const Eigen::VectorXd>& q);
  void begin_state(const Eigen::Ref<const Eigen::VectorXd>& q);
  void pose_body(int body);  // parents first; also the body's bounding and cluster centres
  void ensure(int cluster);  // poses of the cluster's shapes for the current state
  void ensure_all();
  bool check(double padding, Contact* contact);
  bool robot_world(int s, int w, double padding);
  bool robot_robot(int a, int b, double padding);
  double distance_world(int s, int w);
  double distance_self(int a, int b);
  void pose_fcl_robot(int s);

  std::shared_ptr<const CollisionModel> model_;
  std::vector<Eigen::Matrix3d> body_R_;
  std::vector<Eigen::Vector3d> body_p_;
  std::vector<Eigen::Matrix3d> shape_R_;
  std::vector<Eigen::Vector3d> shape_p_;
  std::vector<Eigen::Vector3d> body_center_;
  std::vector<Eigen::Vector3d> cluster_center_;
  std::vector<unsigned long long> cluster_stamp_, body_stamp_;
  unsigned long long stamp_ = 0;
  const double* q_ = nullptr;  // the state being checked (valid during one call)
  std::vector<int> shape_cluster_;
  // The pair that collided last is tested first: successive samples of a planner tend to hit
  // the same obstacle with the same link. Only an ordering; the answer stays exact.
  enum class HintKind { None, World, Self };
  struct CollisionHint {
    HintKind kind = HintKind::None;
    int a = -1, b = -1;  // robot shape; world shape (World) or robot shape (Self)
  } hint_;
  Eigen::Vector3d world_lo_, world_hi_;  // union of the obstacles' boxes
  std::vector<std::shared_ptr<fcl::CollisionObject<double>>> robot_fcl_;
  CollisionCounters counters_;
};

}  // namespace trajcal
