#include "benches/baselines/kdl_ik.hpp"

#include <chrono>
#include <cmath>
#include <kdl/chainfksolverpos_recursive.hpp>
#include <kdl/chainiksolverpos_lma.hpp>
#include <kdl/chainiksolverpos_nr_jl.hpp>
#include <kdl/chainiksolvervel_pinv.hpp>

#include "problems/ik_problem.hpp"

namespace trajcal::baseline {
namespace {

KDL::Frame to_kdl(const Eigen::Isometry3d& T) {
  const Eigen::Matrix3d& R = T.linear();
  return KDL::Frame(KDL::Rotation(R(0, 0), R(0, 1), R(0, 2), R(1, 0), R(1, 1), R(1, 2), R(2, 0),
                                  R(2, 1), R(2, 2)),
                    KDL::Vector(T.translation().x(), T.translation().y(), T.translation().z()));
}

}  // namespace

const char* to_string(KdlIkKind kind) {
  return kind == KdlIkKind::NewtonRaphsonJL ? "kdl_nr_jl" : "kdl_lma";
}

KDL::Chain to_kdl_chain(const Chain& chain) {
  KDL::Chain out;
  for (const ChainSegment& seg : chain.segments()) {
    // Each segment moves along its own z axis after the fixed origin.
    Eigen::Isometry3d origin = Eigen::Isometry3d::Identity();
    origin.linear() = seg.R_origin;
    origin.translation() = seg.p_origin;
    const Eigen::Vector3d a = seg.R_origin.col(2);
    const KDL::Joint joint("j", KDL::Vector(seg.p_origin.x(), seg.p_origin.y(), seg.p_origin.z()),
                           KDL::Vector(a.x(), a.y(), a.z()),
                           seg.prismatic ? KDL::Joint::TransAxis : KDL::Joint::RotAxis);
    out.addSegment(KDL::Segment("s", joint, to_kdl(origin)));
  }
  out.addSegment(KDL::Segment("tip", KDL::Joint(KDL::Joint::Fixed), to_kdl(chain.tip_offset())));
  return out;
}

struct KdlIk::Impl {
  const Chain* chain;
  KdlIkKind kind;
  double tolerance;
  KDL::Chain kdl;
  KDL::JntArray q_min, q_max, q_init, q_out;
  std::unique_ptr<KDL::ChainFkSolverPos_recursive> fk;
  std::unique_ptr<KDL::ChainIkSolverVel_pinv> vel;
  std::unique_ptr<KDL::ChainIkSolverPos_NR_JL> nr;
  std::unique_ptr<KDL::ChainIkSolverPos_LMA> lma;
};

KdlIk::KdlIk(const Chain& chain, KdlIkKind kind, double tolerance) : impl_(new Impl) {
  Impl& s = *impl_;
  s.chain = &chain;
  s.kind = kind;
  s.tolerance = tolerance;
  s.kdl = to_kdl_chain(chain);
  const int n = chain.dof();
  s.q_min.resize(n);
  s.q_max.resize(n);
  s.q_init.resize(n);
  s.q_out.resize(n);
  for (int i = 0; i < n; ++i) {
    s.q_min(i) = std::isfinite(chain.lower_limits()[i]) ? chain.lower_limits()[i] : -1e9;
    s.q_max(i) = std::isfinite(chain.upper_limits()[i]) ? chain.upper_limits()[i] : 1e9;
  }
  s.fk = std::make_unique<KDL::ChainFkSolverPos_recursive>(s.kdl);
  s.vel = std::make_unique<KDL::ChainIkSolverVel_pinv>(s.kdl);
  // TRAC-IK's comparison settings: 100 iterations per attempt, eps = the tolerance.
  if (kind == KdlIkKind::NewtonRaphsonJL)
    s.nr = std::make_unique<KDL::ChainIkSolverPos_NR_JL>(s.kdl, s.q_min, s.q_max, *s.fk, *s.vel,
                                                         100, tolerance);
  else
    s.lma = std::make_unique<KDL::ChainIkSolverPos_LMA>(s.kdl, tolerance, 100);
}

KdlIk::~KdlIk() = default;

KdlIkResult KdlIk::solve(const Eigen::Isometry3d& target, const Eigen::VectorXd& seed,
                         double timeout_s, std::mt19937_64& rng) {
  Impl& s = *impl_;
  const int n = s.chain->dof();
  const auto start = std::chrono::steady_clock::now();
  const auto deadline = start + std::chrono::duration<double>(timeout_s);
  const KDL::Frame goal = to_kdl(target);
  KdlIkResult best;
  best.position_error = best.orientation_error = INFINITY;
  Eigen::VectorXd q(n);
  for (int i = 0; i < n; ++i) s.q_init(i) = seed[i];
  do {
    ++best.attempts;
    if (s.nr)
      s.nr->CartToJnt(s.q_init, goal, s.q_out);
    else
      s.lma->CartToJnt(s.q_init, goal, s.q_out);
    // KDL's solvers may return revolute angles off by whole turns (LMA has no limits at all):
    // shift each by multiples of 2 pi into its limits where possible, as TRAC-IK does.
    bool within = true;
    for (int i = 0; i < n; ++i) {
      q[i] = s.q_out(i);
      if (std::isfinite(q[i]) && s.chain->joint_types()[i] != JointType::Prismatic) {
        while (q[i] < s.q_min(i) - 1e-10 && q[i] + 2 * M_PI <= s.q_max(i) + 1e-10) q[i] += 2 * M_PI;
        while (q[i] > s.q_max(i) + 1e-10 && q[i] - 2 * M_PI >= s.q_min(i) - 1e-10) q[i] -= 2 * M_PI;
      }
      within =
          within && std::isfinite(q[i]) && q[i] >= s.q_min(i) - 1e-10 && q[i] <= s.q_max(i) + 1e-10;
    }
    if (within) {
      const Eigen::Isometry3d T = s.chain->tip_pose(q);
      const double pe = (T.translation() - target.translation()).norm();
      const double oe = rotation_log(T.linear() * target.linear().transpose()).norm();
      if (std::max(pe, oe) < std::max(best.position_error, best.orientation_error)) {
        best.q = q;
        best.position_error = pe;
        best.orientation_error = oe;
      }
      if (pe <= s.tolerance && oe <= s.tolerance) {
        best.success = true;
        break;
      }
    }
    for (int i = 0; i < n; ++i) {
      const double lo = std::max(s.q_min(i), -M_PI * 2), hi = std::min(s.q_max(i), M_PI * 2);
      s.q_init(i) = std::uniform_real_distribution<double>(lo, hi)(rng);
    }
  } while (std::chrono::steady_clock::now() < deadline);
  best.time_us =
      std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - start).count();
  return best;
}

}  // namespace trajcal::baseline
