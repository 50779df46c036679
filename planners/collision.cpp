#include "planners/collision.hpp"

#include <fcl/fcl.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <limits>
#include <map>
#include <random>
#include <set>
#include <sstream>
#include <tuple>

#include "problems/error.hpp"

namespace trajcal {

namespace {

using FclGeometry = fcl::CollisionGeometry<double>;

std::string lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

std::shared_ptr<FclGeometry> make_mesh_geometry(const TriangleMesh& mesh) {
  auto model = std::make_shared<fcl::BVHModel<fcl::OBBRSS<double>>>();
  std::vector<fcl::Vector3<double>> vertices(mesh.vertices.begin(), mesh.vertices.end());
  std::vector<fcl::Triangle> triangles;
  triangles.reserve(mesh.triangles.size());
  for (const auto& t : mesh.triangles) triangles.emplace_back(t[0], t[1], t[2]);
  model->beginModel();
  model->addSubModel(vertices, triangles);
  model->endModel();
  model->computeLocalAABB();
  return model;
}

double mesh_bound(const TriangleMesh& mesh) {
  double r = 0.0;
  for (const auto& v : mesh.vertices) r = std::max(r, v.norm());
  return r;
}

// Closest distance between segments [p0, p1] and [q0, q1].
double segment_segment_distance(const Eigen::Vector3d& p0, const Eigen::Vector3d& p1,
                                const Eigen::Vector3d& q0, const Eigen::Vector3d& q1) {
  const Eigen::Vector3d d1 = p1 - p0, d2 = q1 - q0, r = p0 - q0;
  const double a = d1.squaredNorm(), e = d2.squaredNorm(), f = d2.dot(r);
  double s = 0.0, t = 0.0;
  constexpr double eps = 1e-18;
  if (a <= eps && e <= eps) return r.norm();
  if (a <= eps) {
    t = std::clamp(f / e, 0.0, 1.0);
  } else {
    const double c = d1.dot(r);
    if (e <= eps) {
      s = std::clamp(-c / a, 0.0, 1.0);
    } else {
      const double b = d1.dot(d2), denom = a * e - b * b;
      s = denom > eps ? std::clamp((b * f - c * e) / denom, 0.0, 1.0) : 0.0;
      t = (b * s + f) / e;
      if (t < 0.0) {
        t = 0.0;
        s = std::clamp(-c / a, 0.0, 1.0);
      } else if (t > 1.0) {
        t = 1.0;
        s = std::clamp((b - c) / a, 0.0, 1.0);
      }
    }
  }
  return ((p0 + s * d1) - (q0 + t * d2)).norm();
}

double point_segment_distance(const Eigen::Vector3d& c, const Eigen::Vector3d& a,
                              const Eigen::Vector3d& b) {
  const Eigen::Vector3d ab = b - a;
  const double len2 = ab.squaredNorm();
  const double t = len2 > 0.0 ? std::clamp((c - a).dot(ab) / len2, 0.0, 1.0) : 0.0;
  return (a + t * ab - c).norm();
}

// Signed distance from a point (in the shape frame) to a primitive centred at the origin.
double point_box_distance(const Eigen::Vector3d& local, const Eigen::Vector3d& h) {
  const Eigen::Vector3d d = local.cwiseAbs() - h;
  const double outside = d.cwiseMax(0.0).norm();
  const double inside = std::min(d.maxCoeff(), 0.0);
  return outside + inside;
}

double point_cylinder_distance(const Eigen::Vector3d& local, double radius, double half_length) {
  const double dr = std::sqrt(local.x() * local.x() + local.y() * local.y()) - radius;
  const double dz = std::abs(local.z()) - half_length;
  const double ox = std::max(dr, 0.0), oz = std::max(dz, 0.0);
  const double outside = std::sqrt(ox * ox + oz * oz);
  return outside + std::min(std::max(dr, dz), 0.0);
}

bool sphere_aabb_overlap(const Eigen::Vector3d& c, double r, const Eigen::Vector3d& lo,
                         const Eigen::Vector3d& hi) {
  double d2 = 0.0;
  for (int i = 0; i < 3; ++i) {
    const double v = c[i] < lo[i] ? lo[i] - c[i] : (c[i] > hi[i] ? c[i] - hi[i] : 0.0);
    d2 += v * v;
  }
  return d2 <= r * r;
}

double sphere_aabb_gap(const Eigen::Vector3d& c, double r, const Eigen::Vector3d& lo,
                       const Eigen::Vector3d& hi) {
  double d2 = 0.0;
  for (int i = 0; i < 3; ++i) {
    const double v = c[i] < lo[i] ? lo[i] - c[i] : (c[i] > hi[i] ? c[i] - hi[i] : 0.0);
    d2 += v * v;
  }
  return std::sqrt(d2) - r;
}

std::shared_ptr<FclGeometry> primitive_geometry(GeometryType type, double radius,
                                                double half_length,
                                                const Eigen::Vector3d& half_extents) {
  switch (type) {
    case GeometryType::Sphere: return std::make_shared<fcl::Sphere<double>>(radius);
    case GeometryType::Box: return std::make_shared<fcl::Box<double>>(2.0 * half_extents);
    case GeometryType::Cylinder:
      return std::make_shared<fcl::Cylinder<double>>(radius, 2.0 * half_length);
    case GeometryType::Capsule:
      return std::make_shared<fcl::Capsule<double>>(radius, 2.0 * half_length);
    default: return nullptr;
  }
}

void check_size(double value, const std::string& what) {
  if (!(value > 0.0) || !std::isfinite(value))
    throw Error(what + ": size must be positive and finite (got " + std::to_string(value) + ")");
}

}  // namespace

CollisionModel::CollisionModel(std::shared_ptr<const Model> model, const Srdf* srdf,
                               const Scene& scene, const CollisionModelOptions& options)
    : model_(std::move(model)), scene_(scene), self_collision_(options.self_collision) {
  if (!model_) throw Error("collision model: no robot model");
  const Model& m = *model_;
  const auto& links = m.links();
  const auto& joints = m.joints();

  allowed_ = options.allowed;
  if (srdf)
    for (const auto& d : srdf->disabled_collisions) allowed_.allow(d.link1, d.link2);
  AllowedCollisions scene_allowed = scene.allowed;
  scene_allowed.merge(options.allowed);
  for (const auto& [a, b] : scene.allowed.pairs())
    if (m.find_link(a) >= 0 && m.find_link(b) >= 0) allowed_.allow(a, b);

  // Bodies: links joined by fixed joints are one rigid body.
  std::vector<int> body_of(links.size(), -1);
  std::vector<Eigen::Isometry3d> body_T_link(links.size(), Eigen::Isometry3d::Identity());
  bodies_.push_back(Body{});
  bodies_[0].name = links[0].name;
  bodies_[0].links.push_back(0);
  body_of[0] = 0;
  for (size_t l = 1; l < links.size(); ++l) {
    const int j = links[l].parent_joint;
    const Joint& joint = joints[j];
    const int parent_link = joint.parent_link;
    if (joint.type == JointType::Fixed) {
      body_of[l] = body_of[parent_link];
      body_T_link[l] = body_T_link[parent_link] * joint.origin;
      bodies_[body_of[l]].links.push_back(static_cast<int>(l));
      continue;
    }
    Body b;
    b.parent = body_of[parent_link];
    b.fixed_R = body_T_link[parent_link].linear();
    b.fixed_p = body_T_link[parent_link].translation();
    b.motion = j;
    const JointMotion& mo = m.motions()[j];
    b.prismatic = mo.type == JointType::Prismatic;
    if (b.prismatic) {
      b.A.setZero();
      b.B.setZero();
    } else {
      b.A = b.fixed_R * mo.A;
      b.B = b.fixed_R * mo.B;
    }
    b.C = b.fixed_R * mo.C;
    b.p0 = b.fixed_R * mo.p_origin + b.fixed_p;
    b.axis = b.fixed_R * mo.axis_in_parent;
    b.q_index = mo.q_index;
    b.q_scale = mo.q_scale;
    b.q_offset = mo.q_offset;
    b.links.push_back(static_cast<int>(l));
    b.name = links[l].name;
    body_of[l] = static_cast<int>(bodies_.size());
    bodies_.push_back(b);
  }

  // Robot shapes.
  for (size_t l = 0; l < links.size(); ++l) {
    for (const CollisionGeometry& g : links[l].collisions) {
      RobotShape s;
      s.type = g.type;
      s.body = body_of[l];
      s.link = static_cast<int>(l);
      s.offset = body_T_link[l] * g.origin;
      const std::string what = "link '" + links[l].name + "' collision " + to_string(g.type);
      switch (g.type) {
        case GeometryType::Sphere:
          check_size(g.radius, what);
          s.radius = g.radius;
          s.bound_radius = g.radius;
          break;
        case GeometryType::Box:
          for (int i = 0; i < 3; ++i) check_size(g.box_size[i], what);
          s.half_extents = 0.5 * g.box_size;
          s.bound_radius = s.half_extents.norm();
          break;
        case GeometryType::Cylinder:
        case GeometryType::Capsule:
          check_size(g.radius, what);
          check_size(g.length, what);
          s.radius = g.radius;
          s.half_length = 0.5 * g.length;
          s.bound_radius = g.type == GeometryType::Capsule ? s.radius + s.half_length
                                                           : std::hypot(s.radius, s.half_length);
          break;
        case GeometryType::Mesh: {
          const std::string& file = g.mesh_filename;
          if (lower(std::filesystem::path(file).extension().string()) != ".stl")
            throw Error(what + " '" + file +
                        "': only STL collision meshes are supported (convert it, or give the "
                        "link primitive collision shapes)");
          if (!std::filesystem::exists(file))
            throw Error(what + ": mesh file '" + file + "' not found");
          const TriangleMesh mesh = load_stl(file, g.mesh_scale);
          s.geometry = make_mesh_geometry(mesh);
          s.bound_radius = mesh_bound(mesh);
          break;
        }
      }
      if (!s.geometry)
        s.geometry = primitive_geometry(s.type, s.radius, s.half_length, s.half_extents);
      bodies_[s.body].shapes.push_back(static_cast<int>(robot_shapes_.size()));
      robot_shapes_.push_back(std::move(s));
    }
  }
  for (Body& b : bodies_) {
    if (b.shapes.empty()) continue;
    Eigen::Vector3d c = Eigen::Vector3d::Zero();
    for (int s : b.shapes) c += robot_shapes_[s].offset.translation();
    c /= static_cast<double>(b.shapes.size());
    double r = 0.0;
    for (int s : b.shapes)
      r = std::max(
          r, (robot_shapes_[s].offset.translation() - c).norm() + robot_shapes_[s].bound_radius);
    b.bound_center = c;
    b.bound_radius = r;
  }
  for (size_t bi = 0; bi < bodies_.size(); ++bi) {
    Body& b = bodies_[bi];
    for (int link : b.links) {
      Cluster cluster;
      cluster.body = static_cast<int>(bi);
      for (int s : b.shapes)
        if (robot_shapes_[s].link == link) cluster.shapes.push_back(s);
      if (cluster.shapes.empty()) continue;
      for (int s : cluster.shapes) cluster.center += robot_shapes_[s].offset.translation();
      cluster.center /= static_cast<double>(cluster.shapes.size());
      for (int s : cluster.shapes)
        cluster.radius = std::max(cluster.radius,
                                  (robot_shapes_[s].offset.translation() - cluster.center).norm() +
                                      robot_shapes_[s].bound_radius);
      b.clusters.push_back(static_cast<int>(clusters_.size()));
      clusters_.push_back(std::move(cluster));
    }
  }

  // World shapes.
  for (size_t o = 0; o < scene_.objects.size(); ++o) {
    const SceneObject& object = scene_.objects[o];
    for (const SceneShape& shape : object.shapes) {
      WorldShape w;
      w.type = shape.type;
      w.object = static_cast<int>(o);
      w.pose = shape.pose;
      w.inverse = shape.pose.inverse();
      w.radius = shape.radius;
      w.half_length = 0.5 * shape.length;
      w.half_extents = 0.5 * shape.box_size;
      const Eigen::Matrix3d absR = shape.pose.linear().cwiseAbs();
      Eigen::Vector3d half = Eigen::Vector3d::Zero();
      switch (shape.type) {
        case GeometryType::Sphere: half.setConstant(w.radius); break;
        case GeometryType::Box: half = absR * w.half_extents; break;
        case GeometryType::Cylinder:
          half = absR * Eigen::Vector3d(w.radius, w.radius, w.half_length);
          break;
        case GeometryType::Capsule:
          half = absR * Eigen::Vector3d(w.radius, w.radius, w.half_length + w.radius);
          break;
        case GeometryType::Mesh: {
          if (!shape.mesh || shape.mesh->triangles.empty())
            throw Error("scene object '" + object.id + "': empty mesh");
          Eigen::Vector3d lo = Eigen::Vector3d::Constant(std::numeric_limits<double>::infinity());
          Eigen::Vector3d hi = -lo;
          for (const auto& v : shape.mesh->vertices) {
            const Eigen::Vector3d p = shape.pose * v;
            lo = lo.cwiseMin(p);
            hi = hi.cwiseMax(p);
          }
          w.aabb_min = lo;
          w.aabb_max = hi;
          w.geometry = make_mesh_geometry(*shape.mesh);
          break;
        }
      }
      if (shape.type != GeometryType::Mesh) {
        w.aabb_min = shape.pose.translation() - half;
        w.aabb_max = shape.pose.translation() + half;
        w.geometry = primitive_geometry(w.type, w.radius, w.half_length, w.half_extents);
      }
      w.object_fcl = std::make_shared<fcl::CollisionObject<double>>(
          w.geometry, fcl::Transform3<double>(shape.pose.matrix()));
      w.object_fcl->computeAABB();
      world_shapes_.push_back(std::move(w));
    }
  }
  for (RobotShape& s : robot_shapes_) {
    s.world_mask.assign(world_shapes_.size(), 1);
    for (size_t w = 0; w < world_shapes_.size(); ++w) {
      const std::string& id = scene_.objects[world_shapes_[w].object].id;
      if (scene_allowed.allowed(links[s.link].name, id)) s.world_mask[w] = 0;
    }
  }
  for (int sh : bodies_[0].shapes) {
    fcl::CollisionObject<double> o(robot_shapes_[sh].geometry,
                                   fcl::Transform3<double>(robot_shapes_[sh].offset.matrix()));
    for (size_t w = 0; w < world_shapes_.size() && !root_in_collision(); ++w) {
      if (!robot_shapes_[sh].world_mask[w]) continue;
      fcl::CollisionRequest<double> request;
      fcl::CollisionResult<double> result;
      fcl::collide(&o, world_shapes_[w].object_fcl.get(), request, result);
      if (result.isCollision())
        root_pair_ = {links[robot_shapes_[sh].link].name, world_label(static_cast<int>(w))};
    }
  }

  // Self pairs, grouped by body pair in the order the checker walks them.
  if (self_collision_) {
    for (size_t a = 0; a < robot_shapes_.size(); ++a)
      for (size_t b = a + 1; b < robot_shapes_.size(); ++b) {
        const RobotShape& sa = robot_shapes_[a];
        const RobotShape& sb = robot_shapes_[b];
        if (sa.body == sb.body) continue;
        if (allowed_.allowed(links[sa.link].name, links[sb.link].name)) continue;
        self_pairs_.push_back({static_cast<int>(a), static_cast<int>(b)});
      }
    std::vector<int> cluster_of(robot_shapes_.size(), -1);
    for (size_t c = 0; c < clusters_.size(); ++c)
      for (int sh : clusters_[c].shapes) cluster_of[sh] = static_cast<int>(c);
    // Clusters are numbered body by body, so sorting by cluster pair groups body pairs too.
    const auto key = [&](const SelfPair& p) {
      return std::minmax(cluster_of[p.a], cluster_of[p.b]);
    };
    const auto order = [&](const SelfPair& p) {
      const auto c = key(p);
      const auto b = std::minmax(clusters_[c.first].body, clusters_[c.second].body);
      return std::make_tuple(b.first, b.second, c.first, c.second);
    };
    std::stable_sort(self_pairs_.begin(), self_pairs_.end(),
                     [&](const SelfPair& x, const SelfPair& y) { return order(x) < order(y); });
    for (size_t i = 0; i < self_pairs_.size(); ++i) {
      const auto k = key(self_pairs_[i]);
      if (cluster_pairs_.empty() || cluster_pairs_.back().a != k.first ||
          cluster_pairs_.back().b != k.second)
        cluster_pairs_.push_back({k.first, k.second, static_cast<int>(i), static_cast<int>(i)});
      cluster_pairs_.back().end = static_cast<int>(i) + 1;
    }
    for (size_t c = 0; c < cluster_pairs_.size(); ++c) {
      const auto bk =
          std::minmax(clusters_[cluster_pairs_[c].a].body, clusters_[cluster_pairs_[c].b].body);
      if (body_pairs_.empty() || body_pairs_.back().a != bk.first ||
          body_pairs_.back().b != bk.second)
        body_pairs_.push_back({bk.first, bk.second, static_cast<int>(c), static_cast<int>(c)});
      body_pairs_.back().end = static_cast<int>(c) + 1;
    }
  }

  // Lever arms: rho(body) bounds the distance from the body's frame origin (on its joint's
  // axis) to any point of its own or its descendants' geometry, for every configuration.
  std::vector<double> rho(bodies_.size(), 0.0);
  for (int b = static_cast<int>(bodies_.size()) - 1; b >= 0; --b) {
    for (int s : bodies_[b].shapes)
      rho[b] = std::max(
          rho[b], robot_shapes_[s].offset.translation().norm() + robot_shapes_[s].bound_radius);
  }
  for (int b = static_cast<int>(bodies_.size()) - 1; b >= 1; --b) {
    const Body& body = bodies_[b];
    if (body.parent < 0) continue;
    const JointMotion& mo = m.motions()[body.motion];
    double offset = (body.fixed_R * mo.p_origin + body.fixed_p).norm();
    if (mo.type == JointType::Prismatic) {
      const Joint& j = joints[body.motion];
      const double reach = std::max(std::abs(j.limits.lower), std::abs(j.limits.upper));
      offset += std::isfinite(reach) ? std::abs(mo.q_scale) * reach + std::abs(mo.q_offset) : 1e3;
    }
    rho[body.parent] = std::max(rho[body.parent], offset + rho[b]);
  }
  const size_t nb = bodies_.size();
  body_rho_.assign(nb * nb, 0.0);
  ancestor_.assign(nb * nb, 0);
  for (size_t b = 0; b < nb; ++b) {
    double own = 0.0;
    for (int s : bodies_[b].shapes)
      own = std::max(own,
                     robot_shapes_[s].offset.translation().norm() + robot_shapes_[s].bound_radius);
    double along = 0.0;  // offsets from the current ancestor's origin down to b's origin
    for (int j = static_cast<int>(b); j >= 0; j = bodies_[j].parent) {
      ancestor_[j * nb + b] = 1;
      body_rho_[j * nb + b] = along + own;
      if (j == 0) break;
      const JointMotion& mo = m.motions()[bodies_[j].motion];
      along += (bodies_[j].fixed_R * mo.p_origin + bodies_[j].fixed_p).norm();
      if (mo.type == JointType::Prismatic) {
        const Joint& joint = joints[bodies_[j].motion];
        const double reach = std::max(std::abs(joint.limits.lower), std::abs(joint.limits.upper));
        along += std::isfinite(reach) ? std::abs(mo.q_scale) * reach + std::abs(mo.q_offset) : 1e3;
      }
    }
  }
  lever_arms_ = Eigen::VectorXd::Zero(m.nq());
  for (size_t b = 1; b < bodies_.size(); ++b) {
    const JointMotion& mo = m.motions()[bodies_[b].motion];
    if (mo.q_index < 0) continue;
    const double arm = mo.type == JointType::Prismatic ? 1.0 : rho[b];
    lever_arms_[mo.q_index] += std::abs(mo.q_scale) * arm;
  }
}

std::string CollisionModel::shape_label(int s) const {
  return model_->links()[robot_shapes_[s].link].name;
}

std::string CollisionModel::world_label(int w) const {
  return scene_.objects[world_shapes_[w].object].id;
}

CollisionChecker::CollisionChecker(std::shared_ptr<const CollisionModel> model)
    : model_(std::move(model)) {
  if (!model_) throw Error("collision checker: no collision model");
  const size_t nb = model_->bodies().size(), ns = model_->robot_shapes().size();
  body_R_.assign(nb, Eigen::Matrix3d::Identity());
  body_p_.assign(nb, Eigen::Vector3d::Zero());
  body_center_.assign(nb, Eigen::Vector3d::Zero());
  cluster_center_.assign(model_->clusters().size(), Eigen::Vector3d::Zero());
  cluster_stamp_.assign(model_->clusters().size(), 0);
  body_stamp_.assign(nb, 0);
  // The root body (index 0) stays at the identity: its centres are set once.
  if (nb > 0 && model_->bodies()[0].bound_radius >= 0.0)
    body_center_[0] = model_->bodies()[0].bound_center;
  if (nb > 0)
    for (int c : model_->bodies()[0].clusters) cluster_center_[c] = model_->clusters()[c].center;
  shape_cluster_.assign(ns, -1);
  for (size_t c = 0; c < model_->clusters().size(); ++c)
    for (int s : model_->clusters()[c].shapes) shape_cluster_[s] = static_cast<int>(c);
  world_lo_ = Eigen::Vector3d::Constant(std::numeric_limits<double>::infinity());
  world_hi_ = -world_lo_;
  for (const auto& w : model_->world_shapes()) {
    world_lo_ = world_lo_.cwiseMin(w.aabb_min);
    world_hi_ = world_hi_.cwiseMax(w.aabb_max);
  }
  shape_R_.assign(ns, Eigen::Matrix3d::Identity());
  shape_p_.assign(ns, Eigen::Vector3d::Zero());
  for (const auto& s : model_->robot_shapes())
    robot_fcl_.push_back(std::make_shared<fcl::CollisionObject<double>>(s.geometry));
}

void CollisionChecker::begin_state(const Eigen::Ref<const Eigen::VectorXd>& q) {
  q_ = q.data();
  ++stamp_;  // body and shape poses are computed on first use (pose_body, ensure)
}

void CollisionChecker::pose_body(int b) {
  if (b == 0 || body_stamp_[b] == stamp_) return;  // the root never moves
  const CollisionModel::Body& body = model_->bodies()[b];
  pose_body(body.parent);
  const double v = body.q_index >= 0 ? body.q_scale * q_[body.q_index] + body.q_offset : 0.0;
  const Eigen::Matrix3d& Rp = body_R_[body.parent];
  if (body.prismatic) {
    body_p_[b].noalias() = Rp * (body.p0 + v * body.axis) + body_p_[body.parent];
    body_R_[b].noalias() = Rp * body.C;
  } else {
    double sv, cv;
    fast_sincos(v, sv, cv);
    const Eigen::Matrix3d R_local = cv * body.A + sv * body.B + body.C;
    body_p_[b].noalias() = Rp * body.p0 + body_p_[body.parent];
    body_R_[b].noalias() = Rp * R_local;
  }
  if (body.bound_radius >= 0.0)
    body_center_[b].noalias() = body_R_[b] * body.bound_center + body_p_[b];
  const auto& clusters = model_->clusters();
  for (int c : body.clusters)
    cluster_center_[c].noalias() = body_R_[b] * clusters[c].center + body_p_[b];
  body_stamp_[b] = stamp_;
}

void CollisionChecker::update(const Eigen::Ref<const Eigen::VectorXd>& q) {
  begin_state(q);
  for (size_t b = 1; b < model_->bodies().size(); ++b) pose_body(static_cast<int>(b));
}

void CollisionChecker::ensure(int c) {
  if (cluster_stamp_[c] == stamp_) return;
  cluster_stamp_[c] = stamp_;
  const auto& shapes = model_->robot_shapes();
  for (int s : model_->clusters()[c].shapes) {
    const auto& shape = shapes[s];
    shape_p_[s].noalias() = body_R_[shape.body] * shape.offset.translation() + body_p_[shape.body];
    if (shape.type != GeometryType::Sphere)
      shape_R_[s].noalias() = body_R_[shape.body] * shape.offset.linear();
  }
}

void CollisionChecker::ensure_all() {
  for (size_t c = 0; c < model_->clusters().size(); ++c) ensure(static_cast<int>(c));
}

void CollisionChecker::pose_fcl_robot(int s) {
  fcl::Transform3<double> T = fcl::Transform3<double>::Identity();
  T.linear() = model_->robot_shapes()[s].type == GeometryType::Sphere ? Eigen::Matrix3d::Identity()
                                                                      : shape_R_[s];
  T.translation() = shape_p_[s];
  robot_fcl_[s]->setTransform(T);
  robot_fcl_[s]->computeAABB();
}

bool CollisionChecker::robot_world(int s, int w, double padding) {
  const auto& rs = model_->robot_shapes()[s];
  const auto& ws = model_->world_shapes()[w];
  ++counters_.narrow;
  if (rs.type == GeometryType::Sphere && ws.type != GeometryType::Mesh) {
    const double r = rs.radius + padding;
    const Eigen::Vector3d& c = shape_p_[s];
    switch (ws.type) {
      case GeometryType::Sphere: return (c - ws.pose.translation()).norm() <= r + ws.radius;
      case GeometryType::Box: return point_box_distance(ws.inverse * c, ws.half_extents) <= r;
      case GeometryType::Cylinder:
        return point_cylinder_distance(ws.inverse * c, ws.radius, ws.half_length) <= r;
      case GeometryType::Capsule: {
        const Eigen::Vector3d axis = ws.pose.linear().col(2) * ws.half_length;
        const Eigen::Vector3d& p = ws.pose.translation();
        return point_segment_distance(c, p - axis, p + axis) <= r + ws.radius;
      }
      default: break;
    }
  }
  if (rs.type == GeometryType::Capsule &&
      (ws.type == GeometryType::Sphere || ws.type == GeometryType::Capsule)) {
    const Eigen::Vector3d a = shape_R_[s].col(2) * rs.half_length;
    const double r = rs.radius + padding + ws.radius;
    if (ws.type == GeometryType::Sphere)
      return point_segment_distance(ws.pose.translation(), shape_p_[s] - a, shape_p_[s] + a) <= r;
    const Eigen::Vector3d b = ws.pose.linear().col(2) * ws.half_length;
    const Eigen::Vector3d& p = ws.pose.translation();
    return segment_segment_distance(shape_p_[s] - a, shape_p_[s] + a, p - b, p + b) <= r;
  }
  ++counters_.fcl_calls;
  pose_fcl_robot(s);
  if (padding > 0.0) {
    fcl::DistanceRequest<double> request;
    fcl::DistanceResult<double> result;
    fcl::distance(robot_fcl_[s].get(), ws.object_fcl.get(), request, result);
    return result.min_distance <= padding;
  }
  fcl::CollisionRequest<double> request;
  fcl::CollisionResult<double> result;
  fcl::collide(robot_fcl_[s].get(), ws.object_fcl.get(), request, result);
  return result.isCollision();
}

bool CollisionChecker::robot_robot(int a, int b, double padding) {
  const auto& sa = model_->robot_shapes()[a];
  const auto& sb = model_->robot_shapes()[b];
  ++counters_.narrow;
  const auto is_round = [](GeometryType t) {
    return t == GeometryType::Sphere || t == GeometryType::Capsule;
  };
  if (is_round(sa.type) && is_round(sb.type)) {
    const double r = sa.radius + sb.radius + 2.0 * padding;
    const Eigen::Vector3d ha = sa.type == GeometryType::Capsule
                                   ? Eigen::Vector3d(shape_R_[a].col(2) * sa.half_length)
                                   : Eigen::Vector3d::Zero();
    const Eigen::Vector3d hb = sb.type == GeometryType::Capsule
                                   ? Eigen::Vector3d(shape_R_[b].col(2) * sb.half_length)
                                   : Eigen::Vector3d::Zero();
    if (sa.type == GeometryType::Sphere && sb.type == GeometryType::Sphere)
      return (shape_p_[a] - shape_p_[b]).squaredNorm() <= r * r;
    return segment_segment_distance(shape_p_[a] - ha, shape_p_[a] + ha, shape_p_[b] - hb,
                                    shape_p_[b] + hb) <= r;
  }
  ++counters_.fcl_calls;
  pose_fcl_robot(a);
  pose_fcl_robot(b);
  if (padding > 0.0) {
    fcl::DistanceRequest<double> request;
    fcl::DistanceResult<double> result;
    fcl::distance(robot_fcl_[a].get(), robot_fcl_[b].get(), request, result);
    return result.min_distance <= 2.0 * padding;
  }
  fcl::CollisionRequest<double> request;
  fcl::CollisionResult<double> result;
  fcl::collide(robot_fcl_[a].get(), robot_fcl_[b].get(), request, result);
  return result.isCollision();
}

bool CollisionChecker::check(double padding, Contact* contact) {
  const CollisionModel& cm = *model_;
  if (cm.root_in_collision()) {
    if (contact) *contact = {cm.root_contact().first, cm.root_contact().second};
    return true;
  }
  const auto& bodies = cm.bodies();
  const auto& clusters = cm.clusters();
  const auto& world = cm.world_shapes();
  const auto& shapes = cm.robot_shapes();
  if (hint_.kind != HintKind::None) {
    const int s = hint_.a, o = hint_.b;
    pose_body(shapes[s].body);
    ensure(shape_cluster_[s]);
    bool hit;
    if (hint_.kind == HintKind::World) {
      hit = robot_world(s, o, padding);
    } else {
      pose_body(shapes[o].body);
      ensure(shape_cluster_[o]);
      hit = robot_robot(s, o, padding);
    }
    if (hit) {
      if (contact)
        *contact = {cm.shape_label(s),
                    hint_.kind == HintKind::World ? cm.world_label(o) : cm.shape_label(o)};
      return true;
    }
  }
  // Robot-world; the root body (index 0) never moves and was checked by the model.
  for (size_t b = 1; b < bodies.size(); ++b) {
    const auto& body = bodies[b];
    if (body.bound_radius < 0.0) continue;
    pose_body(static_cast<int>(b));
    if (!sphere_aabb_overlap(body_center_[b], body.bound_radius + padding, world_lo_, world_hi_))
      continue;
    for (size_t w = 0; w < world.size(); ++w) {
      const Eigen::Vector3d& lo = world[w].aabb_min;
      const Eigen::Vector3d& hi = world[w].aabb_max;
      if (!sphere_aabb_overlap(body_center_[b], body.bound_radius + padding, lo, hi)) continue;
      for (int c : body.clusters) {
        if (!sphere_aabb_overlap(cluster_center_[c], clusters[c].radius + padding, lo, hi))
          continue;
        ensure(c);
        for (int s : clusters[c].shapes) {
          if (!shapes[s].world_mask[w]) continue;
          if (!sphere_aabb_overlap(shape_p_[s], shapes[s].bound_radius + padding, lo, hi)) continue;
          if (robot_world(s, static_cast<int>(w), padding)) {
            hint_ = {HintKind::World, s, static_cast<int>(w)};
            if (contact) *contact = {cm.shape_label(s), cm.world_label(static_cast<int>(w))};
            return true;
          }
        }
      }
    }
  }
  const auto& pairs = cm.self_pairs();
  const auto& cluster_pairs = cm.cluster_pairs();
  const auto near = [](const Eigen::Vector3d& a, const Eigen::Vector3d& b, double r) {
    return (a - b).squaredNorm() <= r * r;
  };
  for (const auto& bp : cm.body_pairs()) {
    pose_body(bp.a);
    pose_body(bp.b);
    if (!near(body_center_[bp.a], body_center_[bp.b],
              bodies[bp.a].bound_radius + bodies[bp.b].bound_radius + 2.0 * padding))
      continue;
    for (int c = bp.begin; c < bp.end; ++c) {
      const auto& cp = cluster_pairs[c];
      if (!near(cluster_center_[cp.a], cluster_center_[cp.b],
                clusters[cp.a].radius + clusters[cp.b].radius + 2.0 * padding))
        continue;
      ensure(cp.a);
      ensure(cp.b);
      for (int k = cp.begin; k < cp.end; ++k) {
        const int a = pairs[k].a, b = pairs[k].b;
        if (!near(shape_p_[a], shape_p_[b],
                  shapes[a].bound_radius + shapes[b].bound_radius + 2.0 * padding))
          continue;
        if (robot_robot(a, b, padding)) {
          hint_ = {HintKind::Self, a, b};
          if (contact) *contact = {cm.shape_label(a), cm.shape_label(b)};
          return true;
        }
      }
    }
  }
  return false;
}

bool CollisionChecker::in_collision(const Eigen::Ref<const Eigen::VectorXd>& q, double padding) {
  ++counters_.states;
  begin_state(q);
  const bool hit = check(padding, nullptr);
  counters_.colliding += hit;
  return hit;
}

bool CollisionChecker::in_collision(const Eigen::Ref<const Eigen::VectorXd>& q, Contact& contact,
                                    double padding) {
  ++counters_.states;
  begin_state(q);
  const bool hit = check(padding, &contact);
  counters_.colliding += hit;
  return hit;
}

double CollisionChecker::distance_world(int s, int w) {
  const auto& rs = model_->robot_shapes()[s];
  const auto& ws = model_->world_shapes()[w];
  ++counters_.narrow;
  if (rs.type == GeometryType::Sphere) {
    const Eigen::Vector3d& c = shape_p_[s];
    switch (ws.type) {
      case GeometryType::Sphere: return (c - ws.pose.translation()).norm() - rs.radius - ws.radius;
      case GeometryType::Box:
        return point_box_distance(ws.inverse * c, ws.half_extents) - rs.radius;
      case GeometryType::Cylinder:
        return point_cylinder_distance(ws.inverse * c, ws.radius, ws.half_length) - rs.radius;
      default: break;
    }
  }
  ++counters_.fcl_calls;
  pose_fcl_robot(s);
  fcl::DistanceRequest<double> request;
  fcl::DistanceResult<double> result;
  fcl::distance(robot_fcl_[s].get(), ws.object_fcl.get(), request, result);
  return result.min_distance < 0.0 ? 0.0 : result.min_distance;
}

double CollisionChecker::distance_self(int a, int b) {
  const auto& sa = model_->robot_shapes()[a];
  const auto& sb = model_->robot_shapes()[b];
  ++counters_.narrow;
  if (sa.type == GeometryType::Sphere && sb.type == GeometryType::Sphere)
    return (shape_p_[a] - shape_p_[b]).norm() - sa.radius - sb.radius;
  ++counters_.fcl_calls;
  pose_fcl_robot(a);
  pose_fcl_robot(b);
  fcl::DistanceRequest<double> request;
  fcl::DistanceResult<double> result;
  fcl::distance(robot_fcl_[a].get(), robot_fcl_[b].get(), request, result);
  return result.min_distance < 0.0 ? 0.0 : result.min_distance;
}

void CollisionChecker::colliding_link_pairs(const Eigen::Ref<const Eigen::VectorXd>& q,
                                            std::vector<std::pair<int, int>>& links) {
  ++counters_.states;
  update(q);
  ensure_all();
  links.clear();
  const auto& shapes = model_->robot_shapes();
  for (const auto& p : model_->self_pairs()) {
    const std::pair<int, int> key = std::minmax(shapes[p.a].link, shapes[p.b].link);
    if (std::find(links.begin(), links.end(), key) != links.end()) continue;
    const double r = shapes[p.a].bound_radius + shapes[p.b].bound_radius;
    if ((shape_p_[p.a] - shape_p_[p.b]).squaredNorm() > r * r) continue;
    if (robot_robot(p.a, p.b, 0.0)) links.push_back(key);
  }
}

void CollisionChecker::body_distances(const Eigen::Ref<const Eigen::VectorXd>& q,
                                      double exact_below, std::vector<double>& world_d,
                                      std::vector<double>& pair_d,
                                      const std::vector<char>* world_needed,
                                      const std::vector<char>* pairs_needed) {
  ++counters_.states;
  begin_state(q);
  const CollisionModel& cm = *model_;
  const auto& bodies = cm.bodies();
  const auto& clusters = cm.clusters();
  const auto& world = cm.world_shapes();
  const auto& shapes = cm.robot_shapes();
  constexpr double inf = std::numeric_limits<double>::infinity();
  world_d.resize(bodies.size(), inf);
  pair_d.resize(cm.body_pairs().size(), inf);
  for (size_t b = 1; b < bodies.size(); ++b) {
    if (world_needed && !(*world_needed)[b]) continue;
    world_d[b] = inf;
    if (bodies[b].bound_radius < 0.0) continue;
    pose_body(static_cast<int>(b));
    double& best = world_d[b];
    for (size_t w = 0; w < world.size(); ++w) {
      const Eigen::Vector3d& lo = world[w].aabb_min;
      const Eigen::Vector3d& hi = world[w].aabb_max;
      const double lb = sphere_aabb_gap(body_center_[b], bodies[b].bound_radius, lo, hi);
      if (lb >= best) continue;
      if (lb >= exact_below) {
        best = lb;
        continue;
      }
      for (int c : bodies[b].clusters) {
        const double lc = sphere_aabb_gap(cluster_center_[c], clusters[c].radius, lo, hi);
        if (lc >= best) continue;
        ensure(c);
        for (int s : clusters[c].shapes) {
          if (!shapes[s].world_mask[w]) continue;
          if (sphere_aabb_gap(shape_p_[s], shapes[s].bound_radius, lo, hi) >= best) continue;
          best = std::min(best, distance_world(s, static_cast<int>(w)));
        }
      }
    }
  }
  const auto& pairs = cm.self_pairs();
  const auto& cluster_pairs = cm.cluster_pairs();
  for (size_t k = 0; k < cm.body_pairs().size(); ++k) {
    if (pairs_needed && !(*pairs_needed)[k]) continue;
    const auto& bp = cm.body_pairs()[k];
    pose_body(bp.a);
    pose_body(bp.b);
    double& best = pair_d[k];
    best = inf;
    const double lb = (body_center_[bp.a] - body_center_[bp.b]).norm() - bodies[bp.a].bound_radius -
                      bodies[bp.b].bound_radius;
    if (lb >= exact_below) {
      best = lb;
      continue;
    }
    for (int c = bp.begin; c < bp.end; ++c) {
      const auto& cp = cluster_pairs[c];
      const double lc = (cluster_center_[cp.a] - cluster_center_[cp.b]).norm() -
                        clusters[cp.a].radius - clusters[cp.b].radius;
      if (lc >= best) continue;
      ensure(cp.a);
      ensure(cp.b);
      for (int i = cp.begin; i < cp.end; ++i) {
        const int a = pairs[i].a, b = pairs[i].b;
        const double ls =
            (shape_p_[a] - shape_p_[b]).norm() - shapes[a].bound_radius - shapes[b].bound_radius;
        if (ls >= best) continue;
        best = std::min(best, distance_self(a, b));
      }
    }
  }
}

double CollisionChecker::clearance(const Eigen::Ref<const Eigen::VectorXd>& q) {
  ++counters_.states;
  update(q);
  ensure_all();
  const CollisionModel& cm = *model_;
  const auto& bodies = cm.bodies();
  const auto& world = cm.world_shapes();
  const auto& shapes = cm.robot_shapes();
  double best = std::numeric_limits<double>::infinity();
  for (size_t b = 0; b < bodies.size(); ++b) {
    if (bodies[b].bound_radius < 0.0) continue;
    for (size_t w = 0; w < world.size(); ++w) {
      if (sphere_aabb_gap(body_center_[b], bodies[b].bound_radius, world[w].aabb_min,
                          world[w].aabb_max) >= best)
        continue;
      for (int s : bodies[b].shapes) {
        if (!shapes[s].world_mask[w]) continue;
        if (sphere_aabb_gap(shape_p_[s], shapes[s].bound_radius, world[w].aabb_min,
                            world[w].aabb_max) >= best)
          continue;
        best = std::min(best, distance_world(s, static_cast<int>(w)));
      }
    }
  }
  for (const auto& pair : cm.self_pairs()) {
    const double lower_bound = (shape_p_[pair.a] - shape_p_[pair.b]).norm() -
                               shapes[pair.a].bound_radius - shapes[pair.b].bound_radius;
    if (lower_bound >= best) continue;
    best = std::min(best, distance_self(pair.a, pair.b));
  }
  return best;
}

Srdf generate_disabled_collisions(std::shared_ptr<const Model> model,
                                  const DisabledCollisionsParams& params) {
  if (!model) throw Error("generate_disabled_collisions: no model");
  Scene empty;
  auto cm = std::make_shared<CollisionModel>(model, nullptr, empty);
  const auto& links = model->links();
  const auto& shapes = cm->robot_shapes();
  Srdf srdf;
  srdf.robot_name = model->name();
  std::set<std::pair<int, int>> disabled;
  const auto add = [&](int a, int b, const char* reason) {
    if (a > b) std::swap(a, b);
    if (!disabled.insert({a, b}).second) return;
    srdf.disabled_collisions.push_back({links[a].name, links[b].name, reason});
  };
  // Adjacent: the two bodies joined by one joint (every link of each body).
  const auto& bodies = cm->bodies();
  std::vector<int> link_has_shape(links.size(), 0);
  for (const auto& s : shapes) link_has_shape[s.link] = 1;
  for (size_t b = 1; b < bodies.size(); ++b)
    for (int la : bodies[b].links)
      for (int lb : bodies[bodies[b].parent].links)
        if (link_has_shape[la] && link_has_shape[lb]) add(la, lb, "Adjacent");

  CollisionChecker checker(cm);
  std::vector<std::pair<int, int>> hit;
  checker.colliding_link_pairs(model->neutral_configuration(), hit);
  for (const auto& [a, b] : hit) add(a, b, "Default");

  std::set<std::pair<int, int>> candidates;
  for (const auto& p : cm->self_pairs()) {
    const std::pair<int, int> key = std::minmax(shapes[p.a].link, shapes[p.b].link);
    if (!disabled.count(key)) candidates.insert(key);
  }
  std::map<std::pair<int, int>, int> counts;
  std::mt19937_64 rng(params.rng_seed);
  const Eigen::VectorXd& lo = model->lower_limits();
  const Eigen::VectorXd& hi = model->upper_limits();
  Eigen::VectorXd q(model->nq());
  for (int k = 0; k < params.samples; ++k) {
    for (int i = 0; i < q.size(); ++i) {
      const double a = std::isfinite(lo[i]) ? lo[i] : -M_PI;
      const double b = std::isfinite(hi[i]) ? hi[i] : M_PI;
      q[i] = std::uniform_real_distribution<double>(a, b)(rng);
    }
    checker.colliding_link_pairs(q, hit);
    for (const auto& key : hit) ++counts[key];
  }
  for (const auto& key : candidates) {
    const int n = counts.count(key) ? counts[key] : 0;
    if (n == 0)
      add(key.first, key.second, "Never");
    else if (n >= params.always_fraction * params.samples)
      add(key.first, key.second, "Always");
  }
  return srdf;
}

std::string srdf_to_xml(const Srdf& srdf) {
  std::ostringstream out;
  out << "<?xml version=\"1.0\"?>\n<robot name=\"" << srdf.robot_name << "\">\n";
  for (const auto& g : srdf.groups) {
    out << "  <group name=\"" << g.name << "\">\n";
    for (const auto& [base, tip] : g.chains)
      out << "    <chain base_link=\"" << base << "\" tip_link=\"" << tip << "\"/>\n";
    for (const auto& j : g.joints) out << "    <joint name=\"" << j << "\"/>\n";
    for (const auto& l : g.links) out << "    <link name=\"" << l << "\"/>\n";
    for (const auto& s : g.subgroups) out << "    <group name=\"" << s << "\"/>\n";
    out << "  </group>\n";
  }
  for (const auto& s : srdf.group_states) {
    out << "  <group_state name=\"" << s.name << "\" group=\"" << s.group << "\">\n";
    for (const auto& [j, v] : s.joint_values)
      out << "    <joint name=\"" << j << "\" value=\"" << v << "\"/>\n";
    out << "  </group_state>\n";
  }
  for (const auto& d : srdf.disabled_collisions)
    out << "  <disable_collisions link1=\"" << d.link1 << "\" link2=\"" << d.link2 << "\" reason=\""
        << d.reason << "\"/>\n";
  out << "</robot>\n";
  return out.str();
}

}  // namespace trajcal
