#include "planners/motion_planner.hpp"

#include <ompl/base/MotionValidator.h>
#include <ompl/base/ProblemDefinition.h>
#include <ompl/base/SpaceInformation.h>
#include <ompl/base/StateValidityChecker.h>
#include <ompl/base/goals/GoalStates.h>
#include <ompl/base/objectives/PathLengthOptimizationObjective.h>
#include <ompl/base/spaces/RealVectorStateSpace.h>
#include <ompl/geometric/PathGeometric.h>
#include <ompl/geometric/planners/est/BiEST.h>
#include <ompl/geometric/planners/est/EST.h>
#include <ompl/geometric/planners/fmt/FMT.h>
#include <ompl/geometric/planners/informedtrees/BITstar.h>
#include <ompl/geometric/planners/kpiece/BKPIECE1.h>
#include <ompl/geometric/planners/kpiece/KPIECE1.h>
#include <ompl/geometric/planners/kpiece/LBKPIECE1.h>
#include <ompl/geometric/planners/prm/LazyPRM.h>
#include <ompl/geometric/planners/prm/PRM.h>
#include <ompl/geometric/planners/prm/PRMstar.h>
#include <ompl/geometric/planners/rrt/BiTRRT.h>
#include <ompl/geometric/planners/rrt/LazyRRT.h>
#include <ompl/geometric/planners/rrt/RRT.h>
#include <ompl/geometric/planners/rrt/RRTConnect.h>
#include <ompl/geometric/planners/rrt/RRTstar.h>
#include <ompl/geometric/planners/rrt/TRRT.h>
#include <ompl/geometric/planners/sbl/SBL.h>
#include <ompl/util/Console.h>
#include <ompl/util/RandomNumbers.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <functional>
#include <limits>
#include <map>
#include <mutex>

#include "planners/nearest_neighbors.hpp"
#include "problems/error.hpp"

namespace ob = ompl::base;
namespace og = ompl::geometric;

namespace trajcal {

namespace {

using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

// RRTConnect with our contiguous nearest-neighbour structure (planners/nearest_neighbors.hpp)
// instead of GNAT: on 14-D trees OMPL's distance calls over scattered states were a fifth of
// the planning time. Exact for "RRTConnect"; "RRTConnectSqrt" samples like OMPL's
// NearestNeighborsSqrtApprox (what search() runs for "RRTConnect" unless exact_neighbors).
template <NeighborSearch Policy>
class ContiguousRRTConnect final : public og::RRTConnect {
 public:
  using og::RRTConnect::RRTConnect;
  void setup() override {
    const int n = static_cast<int>(si_->getStateDimension());
    const auto values = [](Motion* const& m) {
      return m->state->as<ob::RealVectorStateSpace::StateType>()->values;
    };
    if (!tStart_)
      tStart_ = std::make_shared<ContiguousNearestNeighbors<Motion*>>(n, values, Policy);
    if (!tGoal_) tGoal_ = std::make_shared<ContiguousNearestNeighbors<Motion*>>(n, values, Policy);
    og::RRTConnect::setup();
  }
};

using PlannerFactory = std::function<ob::PlannerPtr(const ob::SpaceInformationPtr&)>;

template <typename P>
PlannerFactory factory() {
  return [](const ob::SpaceInformationPtr& si) { return std::make_shared<P>(si); };
}

const std::map<std::string, PlannerFactory>& planner_table() {
  static const std::map<std::string, PlannerFactory> table = {
      {"RRTConnect", factory<ContiguousRRTConnect<NeighborSearch::Exact>>()},
      {"RRTConnectSqrt", factory<ContiguousRRTConnect<NeighborSearch::SqrtApproximate>>()},
      {"RRT", factory<og::RRT>()},
      {"RRTstar", factory<og::RRTstar>()},
      {"BITstar", factory<og::BITstar>()},
      {"PRM", factory<og::PRM>()},
      {"PRMstar", factory<og::PRMstar>()},
      {"LazyPRM", factory<og::LazyPRM>()},
      {"KPIECE1", factory<og::KPIECE1>()},
      {"BKPIECE1", factory<og::BKPIECE1>()},
      {"LBKPIECE1", factory<og::LBKPIECE1>()},
      {"EST", factory<og::EST>()},
      {"BiEST", factory<og::BiEST>()},
      {"SBL", factory<og::SBL>()},
      {"LazyRRT", factory<og::LazyRRT>()},
      {"TRRT", factory<og::TRRT>()},
      {"BiTRRT", factory<og::BiTRRT>()},
      {"FMT", factory<og::FMT>()},
  };
  return table;
}

std::string canonical_planner_name(std::string name) {
  const std::string suffix = "kConfigDefault";
  if (name.size() > suffix.size() &&
      name.compare(name.size() - suffix.size(), suffix.size(), suffix) == 0)
    name.erase(name.size() - suffix.size());
  std::string out;
  for (char c : name) out += c == '*' ? std::string("star") : std::string(1, c);
  for (const auto& [key, f] : planner_table())
    if (key.size() == out.size() &&
        std::equal(key.begin(), key.end(), out.begin(), [](char a, char b) {
          return std::tolower(static_cast<unsigned char>(a)) ==
                 std::tolower(static_cast<unsigned char>(b));
        }))
      return key;
  std::string list;
  for (const auto& [key, f] : planner_table()) list += (list.empty() ? "" : ", ") + key;
  throw Error("unknown planner '" + name + "' (known: " + list + ")");
}

// OMPL's sampler with our seed: reproducible sampling per job, whatever thread runs it.
// Uniform samples (the planners' main use) come from a xoshiro256+ generator instead of OMPL's
// mt19937 + generate_canonical, which cost ~3 % of the planning time on the Baxter problems.
class SeededSampler final : public ob::RealVectorStateSampler {
 public:
  SeededSampler(const ob::StateSpace* space, std::uint_fast32_t seed)
      : ob::RealVectorStateSampler(space) {
    rng_.setLocalSeed(seed);
    std::uint64_t x = seed;
    for (auto& word : state_) {  // splitmix64, as the xoshiro authors recommend for seeding
      x += 0x9E3779B97F4A7C15ull;
      std::uint64_t z = x;
      z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
      z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
      word = z ^ (z >> 31);
    }
    const auto& bounds = space->as<ob::RealVectorStateSpace>()->getBounds();
    low_ = bounds.low;
    width_.resize(low_.size());
    for (size_t i = 0; i < low_.size(); ++i) width_[i] = bounds.high[i] - bounds.low[i];
  }
  void sampleUniform(ob::State* state) override {
    double* v = state->as<ob::RealVectorStateSpace::StateType>()->values;
    for (size_t i = 0; i < low_.size(); ++i) v[i] = low_[i] + width_[i] * unit();
  }

 private:
  double unit() {  // [0, 1) from the top 53 bits of xoshiro256+
    const std::uint64_t result = state_[0] + state_[3];
    const std::uint64_t t = state_[1] << 17;
    state_[2] ^= state_[0];
    state_[3] ^= state_[1];
    state_[1] ^= state_[2];
    state_[0] ^= state_[3];
    state_[2] ^= t;
    state_[3] = (state_[3] << 45) | (state_[3] >> 19);
    return static_cast<double>(result >> 11) * 0x1.0p-53;
  }
  std::uint64_t state_[4];
  std::vector<double> low_, width_;
};

void silence_ompl() {
  static std::once_flag once;
  std::call_once(once, [] { ompl::msg::setLogLevel(ompl::msg::LOG_NONE); });
}

}  // namespace

Eigen::VectorXd PlanningGroup::extract(const Eigen::VectorXd& full) const {
  Eigen::VectorXd q(size());
  for (int i = 0; i < size(); ++i) q[i] = full[q_indices[i]];
  return q;
}

void PlanningGroup::insert(const Eigen::VectorXd& group_q, Eigen::VectorXd& full) const {
  for (int i = 0; i < size(); ++i) full[q_indices[i]] = group_q[i];
}

PlanningGroup make_group(const Model& model, const std::string& name,
                         const std::vector<std::string>& joint_names) {
  if (joint_names.empty()) throw Error("planning group '" + name + "' has no joints");
  PlanningGroup g;
  g.name = name;
  for (const auto& j : joint_names) {
    const int index = model.find_joint(j);
    if (index < 0) throw Error("planning group '" + name + "': unknown joint '" + j + "'");
    const Joint& joint = model.joints()[index];
    if (!joint.is_independent())
      throw Error("planning group '" + name + "': joint '" + j + "' is " +
                  (joint.is_mimic() ? "a mimic joint" : "fixed"));
    if (std::find(g.q_indices.begin(), g.q_indices.end(), joint.q_index) != g.q_indices.end())
      throw Error("planning group '" + name + "': joint '" + j + "' listed twice");
    g.q_indices.push_back(joint.q_index);
    g.joint_names.push_back(j);
  }
  g.lower.resize(g.size());
  g.upper.resize(g.size());
  for (int i = 0; i < g.size(); ++i) {
    const double lo = model.lower_limits()[g.q_indices[i]];
    const double hi = model.upper_limits()[g.q_indices[i]];
    g.lower[i] = std::isfinite(lo) ? lo : -M_PI;
    g.upper[i] = std::isfinite(hi) ? hi : M_PI;
  }
  return g;
}

std::vector<std::string> planner_names() {
  std::vector<std::string> names;
  for (const auto& [key, f] : planner_table()) names.push_back(key);
  return names;
}

const char* to_string(PlanStatus status) {
  switch (status) {
    case PlanStatus::Solved: return "solved";
    case PlanStatus::NoSolution: return "no_solution";
    case PlanStatus::InvalidStart: return "invalid_start";
    case PlanStatus::InvalidGoal: return "invalid_goal";
    case PlanStatus::Error: return "error";
  }
  return "error";
}

double path_length(const std::vector<Eigen::VectorXd>& path) {
  double length = 0.0;
  for (size_t i = 1; i < path.size(); ++i) length += (path[i] - path[i - 1]).norm();
  return length;
}

struct MotionPlanner::Ompl {
  std::shared_ptr<ob::RealVectorStateSpace> space;
  ob::SpaceInformationPtr si;
  double resolution = 0.05;
  std::atomic<std::uint_fast32_t> sampler_seed{1};
};

namespace {

class Validity final : public ob::StateValidityChecker {
 public:
  Validity(const ob::SpaceInformationPtr& si, MotionPlanner& planner, int n)
      : ob::StateValidityChecker(si), planner_(planner), q_(n) {}
  bool isValid(const ob::State* state) const override {
    const double* v = state->as<ob::RealVectorStateSpace::StateType>()->values;
    for (int i = 0; i < q_.size(); ++i) q_[i] = v[i];
    return planner_.valid(q_);
  }

 private:
  MotionPlanner& planner_;
  mutable Eigen::VectorXd q_;
};

class Motion final : public ob::MotionValidator {
 public:
  Motion(const ob::SpaceInformationPtr& si, MotionPlanner& planner, const double& resolution, int n)
      : ob::MotionValidator(si), planner_(planner), resolution_(resolution), a_(n), b_(n), q_(n) {}
  bool checkMotion(const ob::State* s1, const ob::State* s2) const override {
    load(s1, a_);
    load(s2, b_);
    if (!planner_.valid(b_)) {
      ++invalid_;
      return false;
    }
    const bool ok = planner_.motion_valid(a_, b_, resolution_);
    ok ? ++valid_ : ++invalid_;
    return ok;
  }
  bool checkMotion(const ob::State* s1, const ob::State* s2,
                   std::pair<ob::State*, double>& last_valid) const override {
    load(s1, a_);
    load(s2, b_);
    const double span = (b_ - a_).cwiseAbs().maxCoeff();
    const int steps = std::max(1, static_cast<int>(std::ceil(span / resolution_)));
    for (int k = 1; k <= steps; ++k) {
      const double t = static_cast<double>(k) / steps;
      q_ = a_ + t * (b_ - a_);
      if (!planner_.valid(q_)) {
        const double t_ok = static_cast<double>(k - 1) / steps;
        if (last_valid.first) si_->getStateSpace()->interpolate(s1, s2, t_ok, last_valid.first);
        last_valid.second = t_ok;
        ++invalid_;
        return false;
      }
    }
    ++valid_;
    return true;
  }

 private:
  static void load(const ob::State* s, Eigen::VectorXd& q) {
    const double* v = s->as<ob::RealVectorStateSpace::StateType>()->values;
    for (int i = 0; i < q.size(); ++i) q[i] = v[i];
  }
  MotionPlanner& planner_;
  const double& resolution_;
  mutable Eigen::VectorXd a_, b_, q_;
};

// The bodies whose own joint is configuration coordinate q_index (several for mimic joints).
std::vector<int> bodies_of_coordinate(const CollisionModel& cm, int q_index) {
  std::vector<int> out;
  for (size_t b = 1; b < cm.bodies().size(); ++b)
    if (cm.bodies()[b].q_index == q_index) out.push_back(static_cast<int>(b));
  return out;
}

// The group's joints split into chains no joint of which moves a body of another (the two arms
// of a dual-arm robot): union of joints where one's body is an ancestor of the other's. One
// chain (a single arm, or joints the model does not place) when it does not split.
std::vector<std::vector<int>> independent_chains(const CollisionModel& cm,
                                                 const PlanningGroup& group) {
  const int n = group.size();
  std::vector<std::vector<int>> bodies_of(n);
  for (int i = 0; i < n; ++i) bodies_of[i] = bodies_of_coordinate(cm, group.q_indices[i]);
  std::vector<int> label(n);
  for (int i = 0; i < n; ++i) {
    if (bodies_of[i].empty()) return {};  // a joint that moves no body: do not split
    label[i] = i;
  }
  const auto coupled = [&](int i, int k) {
    for (int a : bodies_of[i])
      for (int b : bodies_of[k])
        if (cm.is_ancestor_body(a, b) || cm.is_ancestor_body(b, a)) return true;
    return false;
  };
  for (bool changed = true; changed;) {
    changed = false;
    for (int i = 0; i < n; ++i)
      for (int k = i + 1; k < n; ++k)
        if (label[i] != label[k] && coupled(i, k)) {
          const int from = std::max(label[i], label[k]), to = std::min(label[i], label[k]);
          for (int& l : label)
            if (l == from) l = to;
          changed = true;
        }
  }
  std::vector<std::vector<int>> chains;
  for (int i = 0; i < n; ++i) {
    if (label[i] != i) continue;
    chains.emplace_back();
    for (int k = 0; k < n; ++k)
      if (label[k] == i) chains.back().push_back(k);
  }
  return chains;
}

}  // namespace

MotionPlanner::MotionPlanner(std::shared_ptr<const CollisionModel> model, PlanningGroup group,
                             Eigen::VectorXd base)
    : model_(std::move(model)), group_(std::move(group)), base_(std::move(base)), checker_(model_) {
  if (base_.size() != model_->model().nq())
    throw Error("motion planner: base configuration has " + std::to_string(base_.size()) +
                " values, the robot has " + std::to_string(model_->model().nq()));
  full_ = base_;
  silence_ompl();
  ompl_ = std::make_unique<Ompl>();
  const int n = group_.size();
  ompl_->space = std::make_shared<ob::RealVectorStateSpace>(n);
  ob::RealVectorBounds bounds(n);
  for (int i = 0; i < n; ++i) {
    bounds.setLow(i, group_.lower[i]);
    bounds.setHigh(i, group_.upper[i]);
  }
  ompl_->space->setBounds(bounds);
  Ompl* o = ompl_.get();
  ompl_->space->setStateSamplerAllocator([o](const ob::StateSpace* space) -> ob::StateSamplerPtr {
    return std::make_shared<SeededSampler>(space, o->sampler_seed++);
  });
  ompl_->si = std::make_shared<ob::SpaceInformation>(ompl_->space);
  ompl_->si->setStateValidityChecker(std::make_shared<Validity>(ompl_->si, *this, n));
  ompl_->si->setMotionValidator(std::make_shared<Motion>(ompl_->si, *this, ompl_->resolution, n));
  ompl_->si->setup();
  chains_ = independent_chains(*model_, group_);
  // Body pairs whose bodies hang from two different chains.
  if (chains_.size() >= 2) {
    const auto& bodies = model_->bodies();
    std::vector<int> chain_of(bodies.size(), -1);
    for (size_t c = 0; c < chains_.size(); ++c)
      for (int i : chains_[c])
        for (int j : bodies_of_coordinate(*model_, group_.q_indices[i]))
          for (size_t b = 1; b < bodies.size(); ++b)
            if (model_->is_ancestor_body(j, static_cast<int>(b))) chain_of[b] = static_cast<int>(c);
    for (const auto& bp : model_->body_pairs())
      inter_chain_pairs_.push_back(chain_of[bp.a] >= 0 && chain_of[bp.b] >= 0 &&
                                   chain_of[bp.a] != chain_of[bp.b]);
  }
}

MotionPlanner::~MotionPlanner() = default;

void MotionPlanner::set_base(const Eigen::VectorXd& base) {
  if (base.size() != base_.size()) throw Error("motion planner: base configuration size changed");
  base_ = base;
  full_ = base_;
}

Eigen::VectorXd& MotionPlanner::full(const Eigen::VectorXd& group_q) {
  for (int i = 0; i < group_.size(); ++i) full_[group_.q_indices[i]] = group_q[i];
  return full_;
}

bool MotionPlanner::valid(const Eigen::VectorXd& group_q) {
  for (int i = 0; i < group_.size(); ++i)
    if (!(group_q[i] >= group_.lower[i] - 1e-12 && group_q[i] <= group_.upper[i] + 1e-12))
      return false;
  return !checker_.in_collision(full(group_q));
}

bool MotionPlanner::motion_valid(const Eigen::VectorXd& a, const Eigen::VectorXd& b,
                                 double resolution) {
  ++motion_checks_;
  const double span = (b - a).cwiseAbs().maxCoeff();
  const int steps = static_cast<int>(std::ceil(span / resolution));
  if (steps <= 1) return true;
  int stride = 1;
  while (stride < steps) stride *= 2;
  Eigen::VectorXd& q = full_;
  for (int s = stride / 2; s >= 1; s /= 2)
    for (int k = s; k < steps; k += 2 * s) {
      const double t = static_cast<double>(k) / steps;
      for (int i = 0; i < group_.size(); ++i) q[group_.q_indices[i]] = a[i] + t * (b[i] - a[i]);
      if (checker_.in_collision(q)) return false;
    }
  return true;
}

bool MotionPlanner::verify_segment(const Eigen::VectorXd& a, const Eigen::VectorXd& b,
                                   double min_distance, double* min_clearance,
                                   const std::vector<char>* pairs_only) {
  const CollisionModel& cm = *model_;
  const auto& bodies = cm.bodies();
  const auto& motions = cm.model().motions();
  const size_t nb = bodies.size();
  // |dq| per body's joint over the whole segment (t from 0 to 1).
  std::vector<double>& joint_change = joint_change_;
  joint_change.assign(nb, 0.0);
  Eigen::VectorXd& delta_full = delta_full_;
  delta_full.setZero(cm.model().nq());
  for (int i = 0; i < group_.size(); ++i) delta_full[group_.q_indices[i]] = std::abs(b[i] - a[i]);
  for (size_t j = 1; j < nb; ++j) {
    const JointMotion& mo = motions[bodies[j].motion];
    if (mo.q_index >= 0) joint_change[j] = std::abs(mo.q_scale) * delta_full[mo.q_index];
  }
  const auto rate = [&](int j, int body) {
    return motions[bodies[j].motion].type == JointType::Prismatic
               ? joint_change[j]
               : joint_change[j] * cm.body_rho(j, body);
  };
  // Speed bounds (m per unit t): of each body against the static world, and of the two bodies
  // of each checked body pair relative to each other (joints both hang from move them as one).
  std::vector<double>& body_rate = body_rate_;
  body_rate.assign(nb, 0.0);
  for (size_t body = 1; body < nb; ++body)
    for (size_t j = 1; j < nb; ++j)
      if (cm.is_ancestor_body(static_cast<int>(j), static_cast<int>(body)))
        body_rate[body] += rate(static_cast<int>(j), static_cast<int>(body));
  const auto& body_pairs = cm.body_pairs();
  std::vector<double>& pair_rate = pair_rate_;
  pair_rate.assign(body_pairs.size(), 0.0);
  for (size_t k = 0; k < body_pairs.size(); ++k) {
    const int x = body_pairs[k].a, y = body_pairs[k].b;
    for (size_t j = 1; j < nb; ++j) {
      const bool ax = cm.is_ancestor_body(static_cast<int>(j), x);
      const bool ay = cm.is_ancestor_body(static_cast<int>(j), y);
      if (ax && !ay) pair_rate[k] += rate(static_cast<int>(j), x);
      if (ay && !ax) pair_rate[k] += rate(static_cast<int>(j), y);
    }
  }
  if (cm.root_in_collision()) return false;
  Eigen::VectorXd& q = full_;
  constexpr double kExactBelow = 0.05;  // m: farther pairs use bounding-sphere lower bounds
  // Each body (against the world) and each body pair keeps its own horizon: the distance found
  // at t_i guarantees no contact (margin d_min / 2) up to t_i + (d - d_min/2) / speed, so only
  // the items whose horizon is reached are measured again; the step goes to the nearest
  // horizon. Same guarantee as advancing every item together, far fewer distance queries.
  // pairs_only: the world and the other pairs are known clear along this motion (never measured).
  constexpr double never = std::numeric_limits<double>::infinity();
  world_horizon_.assign(nb, pairs_only ? never : -1.0);
  pair_horizon_.assign(body_pairs.size(), -1.0);
  if (pairs_only)
    for (size_t k = 0; k < body_pairs.size(); ++k)
      if (!(*pairs_only)[k]) pair_horizon_[k] = never;
  world_needed_.assign(nb, 0);
  pair_needed_.assign(body_pairs.size(), 0);
  constexpr double inf = std::numeric_limits<double>::infinity();
  double t = 0.0;
  while (true) {
    for (int i = 0; i < group_.size(); ++i) q[group_.q_indices[i]] = a[i] + t * (b[i] - a[i]);
    const bool last = t >= 1.0;  // the end state: every item measured
    for (size_t body = 1; body < nb; ++body)
      world_needed_[body] = (last && !pairs_only) || world_horizon_[body] <= t;
    for (size_t k = 0; k < body_pairs.size(); ++k)
      pair_needed_[k] = (last && (!pairs_only || (*pairs_only)[k])) || pair_horizon_[k] <= t;
    checker_.body_distances(q, kExactBelow, world_distance_, pair_distance_, &world_needed_,
                            &pair_needed_);
    const auto advance = [&](double distance, double speed, double& horizon) {
      if (min_clearance) *min_clearance = std::min(*min_clearance, distance);
      if (!(distance > min_distance)) return false;
      horizon = speed > 0.0 ? t + (distance - 0.5 * min_distance) / speed : inf;
      return true;
    };
    for (size_t body = 1; body < nb; ++body)
      if (world_needed_[body] &&
          !advance(world_distance_[body], body_rate[body], world_horizon_[body]))
        return false;
    for (size_t k = 0; k < body_pairs.size(); ++k)
      if (pair_needed_[k] && !advance(pair_distance_[k], pair_rate[k], pair_horizon_[k]))
        return false;
    if (last) return true;
    double next = inf;
    for (size_t body = 1; body < nb; ++body) next = std::min(next, world_horizon_[body]);
    for (size_t k = 0; k < body_pairs.size(); ++k) next = std::min(next, pair_horizon_[k]);
    t = std::min(1.0, next);
  }
}

bool MotionPlanner::verify_memoized(const Eigen::VectorXd& a, const Eigen::VectorXd& b,
                                    double min_distance, double* min_clearance) {
  for (const VerifiedSegment& v : verified_)
    if (v.min_distance == min_distance && v.a == a && v.b == b) {
      if (min_clearance) *min_clearance = std::min(*min_clearance, v.clearance);
      return v.ok;
    }
  double clearance = std::numeric_limits<double>::infinity();
  const bool ok = verify_segment(a, b, min_distance, &clearance);
  verified_.push_back({a, b, min_distance, clearance, ok});
  if (min_clearance) *min_clearance = std::min(*min_clearance, clearance);
  return ok;
}

std::vector<Eigen::VectorXd> MotionPlanner::shortcut(std::vector<Eigen::VectorXd> path,
                                                     const PlannerParams& params,
                                                     double resolution) {
  const Clock::time_point t0 = Clock::now();
  const auto reduce = [&](std::vector<Eigen::VectorXd>& p) {
    std::vector<Eigen::VectorXd> out{p.front()};
    size_t i = 0;
    while (i + 1 < p.size()) {
      size_t j = p.size() - 1;
      while (j > i + 1 && !(motion_valid(p[i], p[j], resolution) &&
                            verify_memoized(p[i], p[j], params.verify_clearance)))
        --j;
      out.push_back(p[j]);
      i = j;
    }
    p.swap(out);
  };
  if (path.size() > 2) reduce(path);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  for (int it = 0; it < params.shortcut_iterations && path.size() > 2; ++it) {
    if (seconds_since(t0) > params.simplify_time_limit) break;
    std::vector<double> cumulative{0.0};
    for (size_t i = 1; i < path.size(); ++i)
      cumulative.push_back(cumulative.back() + (path[i] - path[i - 1]).norm());
    const double total = cumulative.back();
    if (total <= 0.0) break;
    double s1 = unit(rng_) * total, s2 = unit(rng_) * total;
    if (s1 > s2) std::swap(s1, s2);
    const auto locate = [&](double s, size_t& seg) {
      seg = std::upper_bound(cumulative.begin(), cumulative.end(), s) - cumulative.begin() - 1;
      seg = std::min(seg, path.size() - 2);
      const double len = cumulative[seg + 1] - cumulative[seg];
      const double t = len > 0.0 ? (s - cumulative[seg]) / len : 0.0;
      return Eigen::VectorXd(path[seg] + t * (path[seg + 1] - path[seg]));
    };
    size_t i1, i2;
    const Eigen::VectorXd a = locate(s1, i1);
    const Eigen::VectorXd b = locate(s2, i2);
    if (i1 == i2) continue;  // same segment: nothing to gain
    if (!motion_valid(a, b, resolution) || !verify_memoized(a, b, params.verify_clearance))
      continue;
    std::vector<Eigen::VectorXd> next(path.begin(), path.begin() + i1 + 1);
    next.push_back(a);
    next.push_back(b);
    next.insert(next.end(), path.begin() + i2 + 1, path.end());
    if (path_length(next) < path_length(path) - 1e-9) path.swap(next);
  }
  if (path.size() > 2) reduce(path);
  return path;
}

PlanResult MotionPlanner::plan(const Eigen::VectorXd& start,
                               const std::vector<Eigen::VectorXd>& goals,
                               const PlannerParams& requested) {
  PlannerParams params = requested;  // verify_clearance may be lowered below
  PlanResult result;
  const int n = group_.size();
  const CollisionCounters counters0 = checker_.counters();
  const long long motions0 = motion_checks_;
  CollisionCounters chain_counters;  // of the chain planners (PlannerParams::decompose)
  long long chain_motion_checks = 0;
  const auto finish = [&](PlanStatus status, std::string message) {
    result.status = status;
    result.message = std::move(message);
    const CollisionCounters& c = checker_.counters();
    result.collisions = {c.states - counters0.states + chain_counters.states,
                         c.narrow - counters0.narrow + chain_counters.narrow,
                         c.fcl_calls - counters0.fcl_calls + chain_counters.fcl_calls,
                         c.colliding - counters0.colliding + chain_counters.colliding};
    result.motion_checks = motion_checks_ - motions0 + chain_motion_checks;
    return result;
  };
  const auto check_size = [&](const Eigen::VectorXd& q, const std::string& what) {
    if (q.size() != n)
      throw Error(what + " has " + std::to_string(q.size()) + " values, group '" + group_.name +
                  "' has " + std::to_string(n) + " joints");
    for (int i = 0; i < n; ++i)
      if (!std::isfinite(q[i]))
        throw Error(what + ": joint '" + group_.joint_names[i] + "' is not finite");
  };
  if (!(params.time_limit > 0.0)) throw Error("planner time_limit must be > 0");
  if (!(params.resolution > 0.0)) throw Error("planner resolution must be > 0");
  if (!(params.verify_clearance > 0.0)) throw Error("planner verify_clearance must be > 0");
  check_size(start, "start");
  if (goals.empty()) throw Error("no goal given");
  for (size_t g = 0; g < goals.size(); ++g) check_size(goals[g], "goal " + std::to_string(g));

  rng_.seed(params.seed);
  verified_.clear();
  ompl_->sampler_seed = static_cast<std::uint_fast32_t>(params.seed * 7919 + 1);
  const auto outside = [&](const Eigen::VectorXd& q) -> std::string {
    for (int i = 0; i < n; ++i)
      if (q[i] < group_.lower[i] - 1e-9 || q[i] > group_.upper[i] + 1e-9)
        return "joint '" + group_.joint_names[i] + "' = " + std::to_string(q[i]) +
               " is outside its limits [" + std::to_string(group_.lower[i]) + ", " +
               std::to_string(group_.upper[i]) + "]";
    return "";
  };
  Contact contact;
  if (const std::string bad = outside(start); !bad.empty())
    return finish(PlanStatus::InvalidStart, "start: " + bad);
  if (checker_.in_collision(full(start), contact))
    return finish(PlanStatus::InvalidStart,
                  "start is in collision (" + contact.a + " - " + contact.b + ")");
  std::vector<int> valid_goals;
  std::string goal_problem;
  for (size_t g = 0; g < goals.size(); ++g) {
    if (const std::string bad = outside(goals[g]); !bad.empty()) {
      goal_problem = "goal " + std::to_string(g) + ": " + bad;
      continue;
    }
    if (checker_.in_collision(full(goals[g]), contact)) {
      goal_problem =
          "goal " + std::to_string(g) + " is in collision (" + contact.a + " - " + contact.b + ")";
      continue;
    }
    valid_goals.push_back(static_cast<int>(g));
  }
  if (valid_goals.empty())
    return finish(PlanStatus::InvalidGoal, goals.size() == 1
                                               ? goal_problem
                                               : "every goal is invalid; last: " + goal_problem);

  // The verification proves a clearance above d_min along the whole motion, so d_min cannot
  // exceed the start's or the goal's own clearance. Goals that close are dropped while farther
  // ones remain; otherwise d_min becomes half the larger of them (and of the start's): the path
  // is still proven collision-free, with the margin the end states allow.
  {
    const double d_min = params.verify_clearance;
    std::vector<int> far_goals;
    double closest_start = checker_.clearance(full(start)), best_close = 0.0;
    for (int g : valid_goals) {
      const double c = checker_.clearance(full(goals[g]));
      if (c > d_min)
        far_goals.push_back(g);
      else
        best_close = std::max(best_close, c);
    }
    if (far_goals.empty())
      params.verify_clearance = 0.5 * best_close;
    else
      valid_goals = far_goals;
    if (!(closest_start > d_min))
      params.verify_clearance = std::min(params.verify_clearance, 0.5 * closest_start);
  }
  result.verify_clearance = params.verify_clearance;

  const std::string planner_name = canonical_planner_name(params.planner);
  std::vector<Eigen::VectorXd> usable;
  for (int g : valid_goals) usable.push_back(goals[g]);
  const Clock::time_point t_begin = Clock::now();
  double resolution = params.resolution;
  for (int attempt = 0; attempt <= params.max_replans; ++attempt) {
    result.replans = attempt;
    std::vector<Eigen::VectorXd> raw;
    int reached = -1;
    bool found = false;
    if (attempt == 0 && params.decompose && chains_.size() >= 2) {
      // A straight line to a goal is taken by search() below; only then chain by chain.
      bool straight = false;
      const Clock::time_point t0 = Clock::now();
      for (size_t g = 0; g < usable.size() && !straight; ++g)
        straight = motion_valid(start, usable[g], resolution) &&
                   verify_memoized(start, usable[g], params.verify_clearance);
      result.planning_time_s += seconds_since(t0);
      const double budget = params.decompose_time_fraction * params.time_limit;
      // Goals in order (IK goals come nearest first), each with an equal share of what is left,
      // so one hard goal does not use up the time of the others.
      for (size_t g = 0; g < usable.size() && !straight && !found; ++g) {
        const double left = budget - seconds_since(t_begin);
        if (left <= 0.0) break;
        found =
            plan_by_chains(start, usable[g], params, left / static_cast<double>(usable.size() - g),
                           raw, result, chain_counters, chain_motion_checks);
        if (found) reached = static_cast<int>(g);
      }
    }
    if (!found) {
      const Clock::time_point t0 = Clock::now();
      const double budget = params.time_limit - seconds_since(t_begin);
      found = budget > 0.0 && search(start, usable, params, planner_name, budget, resolution, raw,
                                     reached, result.restarts);
      result.planning_time_s += seconds_since(t0);
    }
    if (!found)
      return finish(PlanStatus::NoSolution, "no path found by " + planner_name + " within " +
                                                std::to_string(params.time_limit) + " s");
    result.goal_index = valid_goals[reached];
    result.raw_waypoints = static_cast<int>(raw.size());

    const Clock::time_point t1 = Clock::now();
    std::vector<Eigen::VectorXd> path = shortcut(raw, params, resolution);
    result.simplification_time_s += seconds_since(t1);

    // Verify every segment; one that fails is repaired locally by a search between its ends
    // at a quarter of the resolution (its shortcut pieces verified the same way).
    const Clock::time_point t2 = Clock::now();
    double clearance = std::numeric_limits<double>::infinity();
    std::vector<Eigen::VectorXd> verified{path.front()};
    bool ok = true;
    for (size_t k = 1; k < path.size() && ok; ++k) {
      if (verify_memoized(path[k - 1], path[k], params.verify_clearance, &clearance)) {
        verified.push_back(path[k]);
        continue;
      }
      const double fine = resolution / 4.0;
      const double repair_budget =
          std::min(0.25 * params.time_limit, params.time_limit - seconds_since(t_begin));
      std::vector<Eigen::VectorXd> piece;
      int unused = 0;
      const Clock::time_point tr = Clock::now();
      ok = repair_budget > 0.0 && search(path[k - 1], {path[k]}, params, planner_name,
                                         repair_budget, fine, piece, unused, result.restarts);
      result.planning_time_s += seconds_since(tr);
      if (!ok) break;
      piece = shortcut(piece, params, fine);
      for (size_t i = 1; i < piece.size() && ok; ++i) {
        ok = verify_memoized(piece[i - 1], piece[i], params.verify_clearance, &clearance);
        verified.push_back(piece[i]);
      }
      if (ok) ++result.repairs;
    }
    result.verification_time_s += seconds_since(t2);
    if (ok) {
      result.path = std::move(verified);
      result.path_length = path_length(result.path);
      result.min_clearance = clearance;
      return finish(PlanStatus::Solved, "solved by " + planner_name);
    }
    resolution /= 4.0;
  }
  return finish(PlanStatus::NoSolution,
                "every path found collided under the continuous verification (resolution down "
                "to " +
                    std::to_string(resolution * 4.0) + " rad)");
}

bool MotionPlanner::plan_by_chains(const Eigen::VectorXd& start, const Eigen::VectorXd& goal,
                                   const PlannerParams& params, double budget,
                                   std::vector<Eigen::VectorXd>& raw, PlanResult& result,
                                   CollisionCounters& chain_counters,
                                   long long& chain_motion_checks) {
  const int m = static_cast<int>(chains_.size());
  if (chain_planners_.empty())
    for (const auto& chain : chains_) {
      std::vector<std::string> names;
      for (int i : chain) names.push_back(group_.joint_names[i]);
      chain_planners_.push_back(std::make_unique<MotionPlanner>(
          model_, make_group(model_->model(), group_.name + ":" + names.front(), names), base_));
    }
  const Clock::time_point t0 = Clock::now();
  std::vector<int> order(m);
  for (int c = 0; c < m; ++c) order[c] = c;
  for (int attempt = 0; attempt < 2; ++attempt) {  // the chains in order, then reversed
    if (attempt == 1) std::reverse(order.begin(), order.end());
    const double attempt_end = seconds_since(t0) + (budget - seconds_since(t0)) / (2 - attempt);
    std::vector<Eigen::VectorXd> path{start};
    std::vector<VerifiedSegment> segments;
    std::vector<std::pair<int, std::vector<Eigen::VectorXd>>> pieces;  // chain, its path
    Eigen::VectorXd current = start;
    std::string names;
    bool ok = true;
    for (int c : order) {
      const std::vector<int>& chain = chains_[c];
      const int k = static_cast<int>(chain.size());
      Eigen::VectorXd from(k), to(k);
      for (int i = 0; i < k; ++i) {
        from[i] = current[chain[i]];
        to[i] = goal[chain[i]];
      }
      if (from == to) continue;
      const double left = attempt_end - seconds_since(t0);
      if (left <= 0.0) {
        ok = false;
        break;
      }
      MotionPlanner& planner = *chain_planners_[c];
      Eigen::VectorXd held = base_;
      group_.insert(current, held);
      planner.set_base(held);
      PlannerParams p = params;
      p.decompose = false;
      p.time_limit = left;
      p.shortcut_iterations = 0;  // the joined path is shortcut in the whole group
      p.seed = params.seed * 1000003 + static_cast<unsigned long>(attempt * m + c + 1);
      const PlanResult r = planner.plan(from, {to}, p);
      result.planning_time_s += r.planning_time_s;
      result.simplification_time_s += r.simplification_time_s;
      result.verification_time_s += r.verification_time_s;
      result.restarts += r.restarts;
      chain_counters.states += r.collisions.states;
      chain_counters.narrow += r.collisions.narrow;
      chain_counters.fcl_calls += r.collisions.fcl_calls;
      chain_counters.colliding += r.collisions.colliding;
      chain_motion_checks += r.motion_checks;
      // A chain planner that had to lower the clearance (a held arm closer than d_min to the
      // moving one at a stage's end) cannot hand its segments to this verification.
      if (r.status != PlanStatus::Solved || r.verify_clearance < params.verify_clearance) {
        ok = false;
        break;
      }
      // The chain's segments with the other chains held are whole-group segments, verified by
      // the chain planner with the same clearance: the whole-group memo takes them as they are.
      for (size_t w = 1; w < r.path.size(); ++w) {
        for (int i = 0; i < k; ++i) current[chain[i]] = r.path[w][i];
        segments.push_back({path.back(), current, params.verify_clearance, r.min_clearance, true});
        path.push_back(current);
      }
      pieces.emplace_back(c, r.path);
      names += (names.empty() ? "" : ", ") + group_.joint_names[chain.front()];
    }
    if (!ok) continue;
    verified_.insert(verified_.end(), segments.begin(), segments.end());
    result.strategy = "chain by chain: " + names;
    // The chains' paths run at once instead, each at the same fraction of its own length. No
    // chain meets the scene or itself any differently, only the chains each other: when that
    // passes the motion check and the verification, it replaces the sequential path.
    if (pieces.size() >= 2) {
      const Clock::time_point t1 = Clock::now();
      std::vector<Eigen::VectorXd> together = simultaneous(start, pieces);
      // Each chain moves along part of a segment its planner verified, against the scene and
      // itself, so only the pairs between chains are left to verify.
      double stage_clearance = std::numeric_limits<double>::infinity();
      for (const auto& s : segments) stage_clearance = std::min(stage_clearance, s.clearance);
      std::vector<VerifiedSegment> joined;
      for (size_t w = 1; w < together.size(); ++w) {
        double clearance = stage_clearance;
        if (!verify_segment(together[w - 1], together[w], params.verify_clearance, &clearance,
                            &inter_chain_pairs_))
          break;
        joined.push_back({together[w - 1], together[w], params.verify_clearance, clearance, true});
      }
      result.simplification_time_s += seconds_since(t1);
      if (joined.size() + 1 == together.size()) {
        verified_.insert(verified_.end(), joined.begin(), joined.end());
        raw = std::move(together);
        result.strategy = "chains at once: " + names;
        return true;
      }
    }
    raw = std::move(path);
    return true;
  }
  return false;
}

std::vector<Eigen::VectorXd> MotionPlanner::simultaneous(
    const Eigen::VectorXd& start,
    const std::vector<std::pair<int, std::vector<Eigen::VectorXd>>>& pieces) const {
  // Each piece by its normalised arc length u in [0, 1]; the joined path has a waypoint at every
  // piece's breakpoints.
  std::vector<std::vector<double>> at(pieces.size());
  std::vector<double> breaks{0.0, 1.0};
  for (size_t p = 0; p < pieces.size(); ++p) {
    const auto& path = pieces[p].second;
    std::vector<double>& u = at[p];
    u.push_back(0.0);
    for (size_t w = 1; w < path.size(); ++w) u.push_back(u.back() + (path[w] - path[w - 1]).norm());
    const double total = u.back();
    for (double& x : u) x = total > 0.0 ? x / total : 1.0;
    breaks.insert(breaks.end(), u.begin(), u.end());
  }
  std::sort(breaks.begin(), breaks.end());
  std::vector<Eigen::VectorXd> out;
  double last = -1.0;
  for (double b : breaks) {
    if (b - last < 1e-12) continue;
    last = b;
    Eigen::VectorXd q = start;
    for (size_t p = 0; p < pieces.size(); ++p) {
      const std::vector<int>& chain = chains_[pieces[p].first];
      const auto& path = pieces[p].second;
      const std::vector<double>& u = at[p];
      size_t w = std::upper_bound(u.begin(), u.end(), b) - u.begin();
      w = std::min(std::max<size_t>(w, 1), path.size() - 1);
      const double span = u[w] - u[w - 1];
      const double t = span > 0.0 ? std::clamp((b - u[w - 1]) / span, 0.0, 1.0) : 1.0;
      const Eigen::VectorXd c = path[w - 1] + t * (path[w] - path[w - 1]);
      for (size_t i = 0; i < chain.size(); ++i) q[chain[i]] = c[static_cast<Eigen::Index>(i)];
    }
    out.push_back(std::move(q));
  }
  return out;
}

bool MotionPlanner::search(const Eigen::VectorXd& start, const std::vector<Eigen::VectorXd>& goals,
                           const PlannerParams& params, const std::string& planner_name,
                           double time_limit, double resolution, std::vector<Eigen::VectorXd>& raw,
                           int& reached, int& runs) {
  const int n = group_.size();
  const double saved_resolution = ompl_->resolution;
  ompl_->resolution = resolution;
  raw.clear();
  // Trivial case: a goal reachable in a straight line.
  for (size_t g = 0; g < goals.size(); ++g)
    if (motion_valid(start, goals[g], resolution) &&
        verify_segment(start, goals[g], params.verify_clearance)) {
      raw = {start, goals[g]};
      reached = static_cast<int>(g);
      ompl_->resolution = saved_resolution;
      return true;
    }
  const Clock::time_point t0 = Clock::now();
  auto pdef = std::make_shared<ob::ProblemDefinition>(ompl_->si);
  ob::ScopedState<> s(ompl_->space);
  for (int i = 0; i < n; ++i) s[i] = start[i];
  pdef->addStartState(s);
  auto goal_states = std::make_shared<ob::GoalStates>(ompl_->si);
  for (const auto& goal : goals) {
    ob::ScopedState<> gs(ompl_->space);
    for (int i = 0; i < n; ++i) gs[i] = goal[i];
    goal_states->addState(gs);
  }
  pdef->setGoal(goal_states);
  auto objective = std::make_shared<ob::PathLengthOptimizationObjective>(ompl_->si);
  if (!params.optimize)
    objective->setCostThreshold(ob::Cost(std::numeric_limits<double>::infinity()));
  pdef->setOptimizationObjective(objective);
  // Restarts: sampling planners' run times are heavy-tailed, so a fresh tree after a growing
  // time slice beats one long run. The last slice takes what is left.
  ob::PlannerStatus status = ob::PlannerStatus::TIMEOUT;
  double slice = params.restart_after > 0.0 ? params.restart_after : time_limit;
  while (true) {
    const double remaining = time_limit - seconds_since(t0);
    if (remaining <= 0.0) break;
    pdef->clearSolutionPaths();
    const std::string run_name =
        planner_name == "RRTConnect" && !params.exact_neighbors ? "RRTConnectSqrt" : planner_name;
    ob::PlannerPtr planner = planner_table().at(run_name)(ompl_->si);
    if (params.range > 0.0 && planner->params().hasParam("range"))
      planner->params().setParam("range", std::to_string(params.range));
    planner->setProblemDefinition(pdef);
    planner->setup();
    status = planner->solve(std::min(slice, remaining));
    ++runs;
    if (status == ob::PlannerStatus::EXACT_SOLUTION) break;
    slice *= 2.0;
  }
  ompl_->resolution = saved_resolution;
  if (status != ob::PlannerStatus::EXACT_SOLUTION) return false;
  const auto& path = *pdef->getSolutionPath()->as<og::PathGeometric>();
  for (size_t k = 0; k < path.getStateCount(); ++k) {
    const double* v = path.getState(k)->as<ob::RealVectorStateSpace::StateType>()->values;
    raw.emplace_back(Eigen::Map<const Eigen::VectorXd>(v, n));
  }
  double best = std::numeric_limits<double>::infinity();
  for (size_t g = 0; g < goals.size(); ++g) {
    const double d = (raw.back() - goals[g]).norm();
    if (d < best) {
      best = d;
      reached = static_cast<int>(g);
    }
  }
  return true;
}

}  // namespace trajcal
