#pragma once
// KDL inverse kinematics as a side-by-side baseline (never our engine): the chain is rebuilt
// for KDL from a trajcal Chain, and each KDL solver is looped with random restarts until the
// same time budget as ours, as in TRAC-IK's comparison protocol.
#include <Eigen/Geometry>
#include <kdl/chain.hpp>
#include <memory>
#include <random>
#include <string>

#include "problems/chain.hpp"

namespace trajcal::baseline {

// Same kinematics as `chain` (one KDL segment per moving joint plus the tip offset).
KDL::Chain to_kdl_chain(const Chain& chain);

enum class KdlIkKind { NewtonRaphsonJL, LevenbergMarquardt };
const char* to_string(KdlIkKind kind);

struct KdlIkResult {
  bool success = false;
  Eigen::VectorXd q;
  double position_error = 0.0, orientation_error = 0.0;
  int attempts = 0;
  double time_us = 0.0;
};

class KdlIk {
 public:
  KdlIk(const Chain& chain, KdlIkKind kind, double tolerance);
  ~KdlIk();
  // Success needs position and orientation errors <= tolerance and joint limits respected,
  // judged with trajcal's FK, exactly as for our solvers.
  KdlIkResult solve(const Eigen::Isometry3d& target, const Eigen::VectorXd& seed, double timeout_s,
                    std::mt19937_64& rng);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace trajcal::baseline
