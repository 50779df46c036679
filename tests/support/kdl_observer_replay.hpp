#pragma once
// Our first-order momentum observer against KDL's ChainExternalWrenchEstimator on the same
// simulated data: the scenario (one 7-DOF run with a torque step) and the replay of KDL's
// estimator over its samples. Shared by tests/solvers/test_observer_simulation.cpp and
// benches/bench_observer.cpp. Header-only: the support library does not link the solvers.
#include <Eigen/Core>
#include <kdl/chain.hpp>
#include <kdl/chainexternalwrenchestimator.hpp>
#include <limits>
#include <stdexcept>

#include "solvers/momentum_observer.hpp"
#include "solvers/observer_simulation.hpp"

namespace trajcal::test {

struct KdlComparisonScenario {
  ObserverSimulationParameters parameters;
  double step = 5.0;         // [N m] on joint 4 (index 3)
  double step_time = 0.3;    // [s], on a sample: both see the same first sample of it
  double observer_gain = 0;  // [1/s] of the first-order observer (and of KDL's)
};

// 1 s of a 7-DOF sinusoid under computed torque, exact velocities, one discrete first-order
// observer without friction compensation, a 5 N m step on joint 4 at 0.3 s.
inline KdlComparisonScenario kdl_comparison_scenario() {
  KdlComparisonScenario s;
  ObserverSimulationParameters& p = s.parameters;
  p.duration = 1.0;
  p.reference.kind = ReferenceKind::Sinusoid;
  p.reference.start = (Eigen::VectorXd(7) << 0.2, 0.6, 0.0, 1.2, 0.0, 0.5, 0.0).finished();
  SinusoidTerm term;
  term.amplitude = Eigen::VectorXd::Constant(7, 0.2);
  term.frequency = (Eigen::VectorXd(7) << 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0).finished();
  term.phase = Eigen::VectorXd::Constant(7, 0.3);
  p.reference.terms.push_back(term);
  p.controller.kind = ControllerKind::ComputedTorque;
  p.controller.kp = Eigen::VectorXd::Constant(1, 400.0);
  p.controller.kd = Eigen::VectorXd::Constant(1, 40.0);
  p.sensors.velocity = VelocityMeasurement::Exact;
  p.continuous_observers = false;
  MomentumObserverParameters first =
      default_momentum_observer_parameters(MomentumObserverKind::FirstOrder);
  first.friction_compensation = false;
  p.observers.push_back(first);
  p.torque_events.push_back({3, s.step_time, std::numeric_limits<double>::infinity(), s.step});
  s.observer_gain = first.gain_k[0];
  return s;
}

// KDL's estimate of the joint torques at every sample of `run` (column k; column 0 is zero),
// with gain `gain` and no filter. KDL's D' is a backward difference against the previous call's
// D, zero before the first call: one call at the start state sets it, a second
// setInitialMomentum clears the integral that call accumulated. Its explicit Euler step wants
// the torque applied over the sample (tau of k - 1). Throws std::runtime_error when KDL fails.
inline Eigen::MatrixXd kdl_external_torque_replay(const KDL::Chain& chain,
                                                  const Eigen::Vector3d& gravity, double gain,
                                                  const ObserverSimulationResult& run) {
  const int n = static_cast<int>(chain.getNrOfJoints());
  KDL::ChainExternalWrenchEstimator kdl(chain, KDL::Vector(gravity.x(), gravity.y(), gravity.z()),
                                        1000.0, gain, 0.0);
  KDL::JntArray q(n), qd(n), tau(n), r(n);
  KDL::Wrench wrench;
  q.data = run.q_measured.col(0);
  qd.data = run.qd_measured.col(0);
  tau.data = run.tau.col(0);
  if (kdl.setInitialMomentum(q, qd) != 0 || kdl.JntToExtWrench(q, qd, tau, wrench) != 0 ||
      kdl.setInitialMomentum(q, qd) != 0)
    throw std::runtime_error("KDL ChainExternalWrenchEstimator: initialisation failed");
  Eigen::MatrixXd out = Eigen::MatrixXd::Zero(n, run.t.size());
  for (long k = 1; k < run.t.size(); ++k) {
    q.data = run.q_measured.col(k);
    qd.data = run.qd_measured.col(k);
    tau.data = run.tau.col(k - 1);
    if (kdl.JntToExtWrench(q, qd, tau, wrench) != 0)
      throw std::runtime_error("KDL ChainExternalWrenchEstimator failed at sample " +
                               std::to_string(k));
    kdl.getEstimatedJntTorque(r);
    out.col(k) = r.data;
  }
  return out;
}

}  // namespace trajcal::test
