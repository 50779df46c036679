#include "benches/baselines/moveit_fcl_baseline.hpp"

#include <fcl/fcl.h>
#include <ompl/base/ScopedState.h>
#include <ompl/base/spaces/RealVectorStateSpace.h>
#include <ompl/geometric/SimpleSetup.h>
#include <ompl/geometric/planners/rrt/RRTConnect.h>
#include <ompl/util/Console.h>

#include <chrono>
#include <mutex>

#include "problems/kinematics.hpp"

namespace ob = ompl::base;
namespace og = ompl::geometric;

namespace trajcal {

namespace {

struct ObjectInfo {
  bool robot = false;
  int index = -1;  // robot shape or world shape
};

}  // namespace

struct MoveItStyleChecker::Impl {
  std::shared_ptr<const CollisionModel> model;
  KinematicsData kin;
  std::vector<std::unique_ptr<fcl::CollisionObject<double>>> robot_objects, world_objects;
  std::vector<ObjectInfo> infos;  // user data, robot objects first then world
  fcl::DynamicAABBTreeCollisionManager<double> robot_manager, world_manager;
  std::vector<std::vector<char>> allowed_self;  // shape x shape
  explicit Impl(std::shared_ptr<const CollisionModel> m)
      : model(std::move(m)), kin(model->model()) {}
};

namespace {

// The filter MoveIt applies in its FCL callback: same link / rigid body, allowed pairs.
bool pair_allowed(const MoveItStyleChecker::Impl& impl, const ObjectInfo& a, const ObjectInfo& b) {
  const CollisionModel& cm = *impl.model;
  if (a.robot && b.robot) return impl.allowed_self[a.index][b.index] != 0;
  if (!a.robot && !b.robot) return true;
  const ObjectInfo& r = a.robot ? a : b;
  const ObjectInfo& w = a.robot ? b : a;
  return cm.robot_shapes()[r.index].world_mask[w.index] == 0;
}

struct Data {
  const MoveItStyleChecker::Impl* impl;
  bool collision = false;
};

bool collide_callback(fcl::CollisionObject<double>* o1, fcl::CollisionObject<double>* o2,
                      void* raw) {
  auto* data = static_cast<Data*>(raw);
  if (data->collision) return true;
  const auto* a = static_cast<const ObjectInfo*>(o1->getUserData());
  const auto* b = static_cast<const ObjectInfo*>(o2->getUserData());
  if (pair_allowed(*data->impl, *a, *b)) return false;
  fcl::CollisionRequest<double> request;
  fcl::CollisionResult<double> result;
  fcl::collide(o1, o2, request, result);
  if (result.isCollision()) data->collision = true;
  return data->collision;
}

}  // namespace

MoveItStyleChecker::MoveItStyleChecker(std::shared_ptr<const CollisionModel> model)
    : impl_(std::make_unique<Impl>(std::move(model))) {
  const CollisionModel& cm = *impl_->model;
  const auto& shapes = cm.robot_shapes();
  const auto& world = cm.world_shapes();
  impl_->infos.resize(shapes.size() + world.size());
  for (size_t s = 0; s < shapes.size(); ++s) {
    impl_->infos[s] = {true, static_cast<int>(s)};
    auto o = std::make_unique<fcl::CollisionObject<double>>(shapes[s].geometry);
    o->setUserData(&impl_->infos[s]);
    impl_->robot_objects.push_back(std::move(o));
  }
  for (size_t w = 0; w < world.size(); ++w) {
    ObjectInfo& info = impl_->infos[shapes.size() + w];
    info = {false, static_cast<int>(w)};
    auto o = std::make_unique<fcl::CollisionObject<double>>(
        world[w].geometry, fcl::Transform3<double>(world[w].pose.matrix()));
    o->computeAABB();
    o->setUserData(&info);
    impl_->world_manager.registerObject(o.get());
    impl_->world_objects.push_back(std::move(o));
  }
  impl_->world_manager.setup();
  for (auto& o : impl_->robot_objects) impl_->robot_manager.registerObject(o.get());
  impl_->robot_manager.setup();
  impl_->allowed_self.assign(shapes.size(), std::vector<char>(shapes.size(), 1));
  if (cm.self_collision())
    for (const auto& p : cm.self_pairs())
      impl_->allowed_self[p.a][p.b] = impl_->allowed_self[p.b][p.a] = 0;
}

MoveItStyleChecker::~MoveItStyleChecker() = default;

bool MoveItStyleChecker::in_collision(const Eigen::Ref<const Eigen::VectorXd>& q) {
  ++states_;
  Impl& impl = *impl_;
  const CollisionModel& cm = *impl.model;
  forward_kinematics(cm.model(), impl.kin, q);
  const auto& shapes = cm.robot_shapes();
  for (size_t s = 0; s < shapes.size(); ++s) {
    const auto& shape = shapes[s];
    // Whole-tree FK, then the body (first link) transform times the shape offset.
    const int body_link = cm.bodies()[shape.body].links.front();
    const Eigen::Isometry3d pose = impl.kin.link_pose[body_link] * shape.offset;
    impl.robot_objects[s]->setTransform(fcl::Transform3<double>(pose.matrix()));
    impl.robot_objects[s]->computeAABB();
  }
  impl.robot_manager.update();
  Data data{&impl};
  impl.robot_manager.collide(&impl.world_manager, &data, collide_callback);
  if (data.collision) return true;
  if (cm.self_collision()) impl.robot_manager.collide(&data, collide_callback);
  return data.collision;
}

BaselineResult plan_moveit_style(std::shared_ptr<const CollisionModel> model,
                                 const PlanningGroup& group, const Eigen::VectorXd& base,
                                 const Eigen::VectorXd& start, const Eigen::VectorXd& goal,
                                 const BaselineParams& params) {
  static std::once_flag once;
  std::call_once(once, [] { ompl::msg::setLogLevel(ompl::msg::LOG_NONE); });
  const int n = group.size();
  auto space = std::make_shared<ob::RealVectorStateSpace>(n);
  ob::RealVectorBounds bounds(n);
  for (int i = 0; i < n; ++i) {
    bounds.setLow(i, group.lower[i]);
    bounds.setHigh(i, group.upper[i]);
  }
  space->setBounds(bounds);
  og::SimpleSetup setup(space);
  auto checker = std::make_shared<MoveItStyleChecker>(model);
  auto full = std::make_shared<Eigen::VectorXd>(base);
  setup.setStateValidityChecker([checker, full, &group, n](const ob::State* s) {
    const double* v = s->as<ob::RealVectorStateSpace::StateType>()->values;
    for (int i = 0; i < n; ++i) (*full)[group.q_indices[i]] = v[i];
    return !checker->in_collision(*full);
  });
  ob::ScopedState<> s(space), g(space);
  for (int i = 0; i < n; ++i) {
    s[i] = start[i];
    g[i] = goal[i];
  }
  setup.setStartAndGoalStates(s, g);
  auto planner = std::make_shared<og::RRTConnect>(setup.getSpaceInformation());
  if (params.range > 0.0) planner->setRange(params.range);
  setup.setPlanner(planner);
  setup.setup();
  BaselineResult result;
  const auto t0 = std::chrono::steady_clock::now();
  const ob::PlannerStatus status = setup.solve(params.time_limit);
  result.planning_time_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  result.solved = status == ob::PlannerStatus::EXACT_SOLUTION;
  if (result.solved) {
    if (params.simplify) {
      const auto t1 = std::chrono::steady_clock::now();
      setup.simplifySolution();
      result.simplification_time_s =
          std::chrono::duration<double>(std::chrono::steady_clock::now() - t1).count();
    }
    const auto& path = setup.getSolutionPath();
    for (size_t k = 0; k < path.getStateCount(); ++k) {
      const double* v = path.getState(k)->as<ob::RealVectorStateSpace::StateType>()->values;
      result.path.emplace_back(Eigen::Map<const Eigen::VectorXd>(v, n));
    }
    result.path_length = path_length(result.path);
  }
  result.states_checked = checker->states();
  return result;
}

}  // namespace trajcal
