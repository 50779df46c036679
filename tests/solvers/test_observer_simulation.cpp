// Closed-loop observer simulation (solvers/observer_simulation.cpp): the CVODE plant, the
// continuous and discrete observers on it, events and contacts, sensors, and KDL's
// ChainExternalWrenchEstimator (a first-order momentum observer) on the same simulated data.
#include <gtest/gtest.h>

#include <cmath>
#include <kdl/chainexternalwrenchestimator.hpp>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "problems/dynamics.hpp"
#include "problems/error.hpp"
#include "problems/robot.hpp"
#include "solvers/momentum_observer.hpp"
#include "solvers/observer_simulation.hpp"
#include "tests/support/kdl_from_urdf.hpp"
#include "tests/support/kdl_observer_replay.hpp"
#include "tests/support/test_support.hpp"

namespace trajcal::test {
namespace {

RigidBodyModel two_link() {
  const Robot robot = load_robot("two-link-arm");
  const Chain chain = robot.resolve_chain("arm");
  return RigidBodyModel(*robot.model, chain.base_frame(), chain.tip_frame());
}

RigidBodyModel medarm_left() {
  const Robot robot = load_robot("medarm");
  return RigidBodyModel(*robot.model, "left_mount", "left_tool");
}

// Exact measurements, no noise, PD + gravity holding `hold`.
ObserverSimulationParameters clean(int dof, const Eigen::VectorXd& hold, double duration) {
  ObserverSimulationParameters p;
  p.duration = duration;
  p.reference.kind = ReferenceKind::Hold;
  p.reference.start = hold;
  p.controller.kind = ControllerKind::PdGravity;
  p.controller.kp = Eigen::VectorXd::Constant(1, 200.0);
  p.controller.kd = Eigen::VectorXd::Constant(1, 20.0);
  p.sensors.velocity = VelocityMeasurement::Exact;
  p.sensors.counts_per_rev = 0;
  p.rel_tol = 1e-9;
  p.abs_tol = 1e-11;
  for (MomentumObserverKind kind :
       {MomentumObserverKind::FirstOrder, MomentumObserverKind::SecondOrder,
        MomentumObserverKind::Improved})
    p.observers.push_back(default_momentum_observer_parameters(kind));
  (void)dof;
  return p;
}

long sample_at(const ObserverSimulationResult& r, double t) {
  return std::lround(t / (r.t[1] - r.t[0]));
}

TEST(ObserverSimulation, FreeMotionConservesEnergy) {
  const RigidBodyModel arm = two_link();
  ObserverSimulationParameters p;
  p.duration = 2.0;
  p.controller.kind = ControllerKind::None;
  p.reference.kind = ReferenceKind::Hold;
  p.reference.start = Eigen::Vector2d(0.5, -0.3);
  p.initial_qd = Eigen::Vector2d(1.5, -2.0);
  p.sensors.velocity = VelocityMeasurement::Exact;
  p.rel_tol = 1e-11;
  p.abs_tol = 1e-13;
  const ObserverSimulationResult r = simulate_observers(arm, arm, p);
  ASSERT_TRUE(r.ok) << r.message;
  RigidBodyData data(arm);
  const double e0 = mechanical_energy(arm, data, r.q.col(0), r.qd.col(0));
  double worst = 0;
  for (long k = 0; k < r.t.size(); ++k)
    worst = std::max(worst, std::abs(mechanical_energy(arm, data, r.q.col(k), r.qd.col(k)) - e0));
  const double scale = std::abs(e0) + 0.5 * r.qd.col(0).squaredNorm();
  EXPECT_LT(worst / scale, 1e-7) << "energy " << e0 << " J, worst drift " << worst << " J";
  // It really moved (a double pendulum, not a resting arm).
  EXPECT_GT((r.q.col(r.t.size() - 1) - r.q.col(0)).norm(), 0.5);
  EXPECT_EQ(r.counts.samples, 2001);
  EXPECT_GT(r.counts.reinitialisations, 1990);  // every sample
}

// Exact model, no friction: every observer's residual is its transfer function applied to the
// true external torque, while the arm is pushed away from its set point.
TEST(ObserverSimulation, TorqueStepResidualsFollowTheirTransferFunctions) {
  const RigidBodyModel arm = two_link();
  const double t_step = 0.2, torque = 5.0;
  ObserverSimulationParameters p = clean(2, Eigen::Vector2d(0.4, 0.8), 1.0);
  // Constant damping for the improved observer, so its transfer function is linear.
  p.observers[2].variable_damping = false;
  p.observers[2].k2 = Eigen::VectorXd::Constant(1, 0.01);
  p.torque_events.push_back({1, t_step, std::numeric_limits<double>::infinity(), torque});
  const ObserverSimulationResult r = simulate_observers(arm, arm, p);
  ASSERT_TRUE(r.ok) << r.message;
  ASSERT_EQ(r.r_continuous.size(), 3u);
  ASSERT_EQ(r.r_discrete.size(), 3u);
  EXPECT_GT(r.qd.row(1).cwiseAbs().maxCoeff(), 0.05);  // the step moved the arm

  for (size_t o = 0; o < 3; ++o) {
    const MomentumObserverParameters& op = p.observers[o];
    const double k = op.gain_k.size() ? op.gain_k[0] : 0.0;
    const double k1 = op.k1.size() ? op.k1[0] : 0.0, k2 = op.k2.size() ? op.k2[0] : 0.0;
    SCOPED_TRACE(momentum_observer_kind_name(op.kind));
    double worst_c = 0, worst_d = 0;
    for (long i = 0; i < r.t.size(); ++i) {
      const double expected =
          torque * momentum_observer_step_response(op.kind, k, k1, k2, r.t[i] - t_step);
      worst_c = std::max(worst_c, std::abs(r.r_continuous[o](1, i) - expected));
      worst_d = std::max(worst_d, std::abs(r.r_discrete[o](1, i) - expected));
      ASSERT_LT(std::abs(r.r_continuous[o](0, i)), 1e-3 * torque) << "joint 1 at " << r.t[i];
    }
    // Continuous: the CVODE solution of the observer ODE; discrete: exact ZOH discretisation
    // of the same ODE with the trapezoid beta integral (the input is piecewise smooth here).
    EXPECT_LT(worst_c / torque, 1e-3);
    EXPECT_LT(worst_d / torque, 1e-2);
    // After settling: within 1e-3 relative (continuous) of the true torque.
    const long end = r.t.size() - 1;
    EXPECT_NEAR(r.r_continuous[o](1, end), torque, 1e-3 * torque);
    EXPECT_NEAR(r.r_discrete[o](1, end), torque, 2e-3 * torque);
    std::cout << momentum_observer_kind_name(op.kind) << ": max |r - H*tau_ext| continuous "
              << worst_c << " N m, discrete " << worst_d << " N m\n";
  }
}

TEST(ObserverSimulation, StopsAndRestartsExactlyAtEventTimes) {
  const RigidBodyModel arm = two_link();
  ObserverSimulationParameters p = clean(2, Eigen::Vector2d(0.4, 0.8), 0.5);
  const TorqueEvent pulse{0, 0.2503, 0.1, -3.0};  // between samples, both ends
  p.torque_events.push_back(pulse);
  const ObserverSimulationResult r = simulate_observers(arm, arm, p);
  ASSERT_TRUE(r.ok) << r.message;
  ASSERT_EQ(r.discontinuities.size(), 2u);
  EXPECT_EQ(r.discontinuities[0], pulse.start);
  EXPECT_EQ(r.discontinuities[1], pulse.start + pulse.duration);
  // The true external torque at the samples: 0 before, the pulse inside, 0 after.
  EXPECT_EQ(r.tau_ext(0, sample_at(r, 0.250)), 0.0);
  EXPECT_EQ(r.tau_ext(0, sample_at(r, 0.251)), -3.0);
  EXPECT_EQ(r.tau_ext(0, sample_at(r, 0.350)), -3.0);
  EXPECT_EQ(r.tau_ext(0, sample_at(r, 0.351)), 0.0);
  // The first-order residual at 0.251 s saw 0.7 ms of the pulse: 3 (1 - exp(-50 * 0.0007)).
  EXPECT_NEAR(r.r_continuous[0](0, sample_at(r, 0.251)), -3.0 * -std::expm1(-50 * 0.0007), 1e-4);
}

TEST(ObserverSimulation, JointWallContactIsFoundByRootFinding) {
  const RigidBodyModel arm = two_link();
  ObserverSimulationParameters p = clean(2, Eigen::Vector2d(0.4, 0.0), 1.5);
  p.reference.kind = ReferenceKind::Quintic;
  p.reference.goal = Eigen::Vector2d(0.4, 0.6);
  p.reference.start_time = 0.1;
  p.reference.duration = 0.6;
  ContactEvent wall;
  wall.kind = ContactKind::Joint;
  wall.joint = 1;
  wall.position = 0.3;
  wall.side = 1.0;
  wall.stiffness = 2000.0;  // N m/rad
  wall.damping = 5.0;
  p.contacts.push_back(wall);
  const ObserverSimulationResult r = simulate_observers(arm, arm, p);
  ASSERT_TRUE(r.ok) << r.message;
  ASSERT_GE(r.counts.roots, 1);
  ASSERT_FALSE(r.discontinuities.empty());
  const double t_contact = r.discontinuities[0];
  const long k = static_cast<long>(std::ceil(t_contact / 1e-3));
  ASSERT_GT(k, 0);
  // The root lies between the last sample before the wall and the first one inside.
  EXPECT_LT(r.q(1, k - 1), 0.3);
  EXPECT_GE(r.q(1, k), 0.3 - 1e-9);
  EXPECT_EQ(r.tau_ext(1, k - 1), 0.0);
  EXPECT_LT(r.tau_ext(1, k), 0.0);
  // The wall holds the arm: the controller pushes 0.3 rad further but the joint stops a few
  // hundredths inside, where the spring balances the PD torque; the force is -k delta - d delta'.
  const long end = r.t.size() - 1;
  EXPECT_GT(r.q(1, end), 0.3);
  EXPECT_LT(r.q(1, end), 0.3 + 0.1);
  const double delta = r.q(1, end) - 0.3;
  EXPECT_NEAR(r.tau_ext(1, end), -(2000.0 * delta + 5.0 * r.qd(1, end)), 1e-9);
  // With an exact model every residual ends at the contact torque.
  for (size_t o = 0; o < 3; ++o) {
    EXPECT_NEAR(r.r_continuous[o](1, end), r.tau_ext(1, end), 1e-2 * std::abs(r.tau_ext(1, end)));
    EXPECT_NEAR(r.r_discrete[o](1, end), r.tau_ext(1, end), 2e-2 * std::abs(r.tau_ext(1, end)));
  }
}

TEST(ObserverSimulation, PlaneContactTorqueIsTheJacobianTransposeOfTheSpringForce) {
  const RigidBodyModel arm = two_link();
  // The arm holds its tip above z = -0.2 and is driven down through a plane at z = 0.05.
  ObserverSimulationParameters p = clean(2, Eigen::Vector2d(0.5, -0.5), 1.0);
  p.reference.kind = ReferenceKind::Quintic;
  p.reference.goal = Eigen::Vector2d(-0.2, -0.3);
  p.reference.duration = 0.5;
  ContactEvent plane;
  plane.kind = ContactKind::Cartesian;
  plane.point = Eigen::Vector3d(0, 0, 0.05);
  plane.normal = Eigen::Vector3d(0, 0, 2);  // normalised by the simulation
  plane.stiffness = 5000;
  plane.damping = 20;
  plane.start = 0.05;
  p.contacts.push_back(plane);
  const ObserverSimulationResult r = simulate_observers(arm, arm, p);
  ASSERT_TRUE(r.ok) << r.message;
  ASSERT_GE(r.counts.roots, 1);
  ChainData cd(arm.chain());
  Eigen::Matrix<double, 6, Eigen::Dynamic> J(6, 2);
  int in_contact = 0;
  for (long k = 0; k < r.t.size(); ++k) {
    const Eigen::Isometry3d T = arm.chain().jacobian(cd, r.q.col(k), J);
    const double delta = 0.05 - T.translation().z();
    const double delta_dot = -(J.topRows<3>() * r.qd.col(k)).z();
    const double f = std::max(0.0, 5000 * delta + 20 * delta_dot);
    if (r.tau_ext.col(k).norm() == 0) continue;
    ++in_contact;
    const Eigen::Vector2d expected = J.topRows<3>().transpose() * Eigen::Vector3d(0, 0, f);
    ASSERT_LT((r.tau_ext.col(k) - expected).norm(), 1e-9) << "t = " << r.t[k];
  }
  EXPECT_GT(in_contact, 100);
}

TEST(ObserverSimulation, SensorsQuantiseAndAddSeededNoise) {
  const RigidBodyModel arm = two_link();
  ObserverSimulationParameters p = clean(2, Eigen::Vector2d(0.4, 0.8), 1.0);
  p.reference.kind = ReferenceKind::Sinusoid;
  p.reference.terms.push_back(
      {Eigen::Vector2d(0.2, 0.3), Eigen::Vector2d(0.5, 0.7), Eigen::Vector2d(0, 0)});
  p.sensors.counts_per_rev = 4096;
  p.sensors.velocity = VelocityMeasurement::Difference;
  p.sensors.torque_noise = Eigen::VectorXd::Constant(1, 0.1);
  p.sensors.seed = 7;
  p.rel_tol = 1e-6;
  p.abs_tol = 1e-8;
  const ObserverSimulationResult a = simulate_observers(arm, arm, p);
  const ObserverSimulationResult b = simulate_observers(arm, arm, p);
  ASSERT_TRUE(a.ok && b.ok);
  const double step = 2 * M_PI / 4096;
  double noise2 = 0;
  long count = 0;
  for (long k = 1; k < a.t.size(); ++k) {
    for (int j = 0; j < 2; ++j) {
      const double counts = a.q_measured(j, k) / step;
      ASSERT_NEAR(counts, std::round(counts), 1e-6);
      ASSERT_LE(std::abs(a.q_measured(j, k) - a.q(j, k)), 0.5 * step + 1e-12);
      ASSERT_NEAR(a.qd_measured(j, k), (a.q_measured(j, k) - a.q_measured(j, k - 1)) / 1e-3, 1e-9);
      // The measured torque: the mean of the ZOH torques before and after t_k, plus noise.
      const double n = a.tau_measured(j, k) - 0.5 * (a.tau(j, k - 1) + a.tau(j, k));
      noise2 += n * n;
      ++count;
    }
  }
  EXPECT_NEAR(std::sqrt(noise2 / count), 0.1, 0.01);
  EXPECT_EQ(a.tau_measured, b.tau_measured);  // seeded
  EXPECT_EQ(a.r_discrete[2], b.r_discrete[2]);
  p.sensors.seed = 8;
  const ObserverSimulationResult c = simulate_observers(arm, arm, p);
  EXPECT_NE(a.tau_measured, c.tau_measured);
}

TEST(ObserverSimulation, Rk4PlantAgreesWithCvode) {
  const RigidBodyModel arm = two_link();
  ObserverSimulationParameters p = clean(2, Eigen::Vector2d(0.4, 0.8), 1.0);
  p.reference.kind = ReferenceKind::Sinusoid;
  p.reference.terms.push_back(
      {Eigen::Vector2d(0.3, 0.4), Eigen::Vector2d(0.5, 0.7), Eigen::Vector2d(0, 0)});
  const ObserverSimulationResult cv = simulate_observers(arm, arm, p);
  p.integrator = PlantIntegrator::Rk4;
  p.rk4_substeps = 2;
  const ObserverSimulationResult rk = simulate_observers(arm, arm, p);
  ASSERT_TRUE(cv.ok && rk.ok);
  EXPECT_TRUE(rk.r_continuous.empty());
  EXPECT_LT((cv.q - rk.q).cwiseAbs().maxCoeff(), 1e-7);
  EXPECT_LT((cv.r_discrete[2] - rk.r_discrete[2]).cwiseAbs().maxCoeff(), 1e-4);
  // Events need the CVODE plant.
  p.torque_events.push_back({0, 0.5, 0.1, 1.0});
  EXPECT_THROW(simulate_observers(arm, arm, p), Error);
}

// A continuous controller (inside the right-hand side) tracks like the 1 kHz sampled one to
// within what the ZOH changes, and CVODE then restarts only at the events.
TEST(ObserverSimulation, ContinuousControllerMatchesTheSampledLoopWithoutPerSampleRestarts) {
  const RigidBodyModel arm = two_link();
  ObserverSimulationParameters p = clean(2, Eigen::Vector2d(0.4, 0.8), 1.0);
  p.reference.kind = ReferenceKind::Sinusoid;
  p.reference.terms.push_back(
      {Eigen::Vector2d(0.3, 0.4), Eigen::Vector2d(0.5, 0.7), Eigen::Vector2d(0, 0)});
  const TorqueEvent step{1, 0.5003, std::numeric_limits<double>::infinity(), 5.0};
  p.torque_events.push_back(step);
  const ObserverSimulationResult sampled = simulate_observers(arm, arm, p);
  p.controller.timing = ControllerTiming::Continuous;
  const ObserverSimulationResult continuous = simulate_observers(arm, arm, p);
  ASSERT_TRUE(sampled.ok && continuous.ok) << sampled.message << continuous.message;
  EXPECT_EQ(sampled.counts.reinitialisations, sampled.counts.samples - 2 + 1);
  EXPECT_EQ(continuous.counts.reinitialisations, 1);  // the step only
  ASSERT_EQ(continuous.discontinuities.size(), 1u);
  EXPECT_EQ(continuous.discontinuities[0], step.start);
  // A 1 ms ZOH delay in a 200 N m/rad loop moves q by well under a milliradian here.
  EXPECT_LT((sampled.q - continuous.q).cwiseAbs().maxCoeff(), 1e-3);
  // Both see the step: every observer's residual ends near 5 N m on joint 2.
  for (size_t o = 0; o < continuous.r_discrete.size(); ++o) {
    SCOPED_TRACE(continuous.observer_names[o]);
    EXPECT_NEAR(continuous.r_discrete[o](1, continuous.t.size() - 1), 5.0, 0.05);
    EXPECT_NEAR(continuous.r_continuous[o](1, continuous.t.size() - 1), 5.0, 0.05);
  }
  // The RK4 plant evaluates the continuous controller at its stages: same run without events.
  p.torque_events.clear();
  const ObserverSimulationResult cv = simulate_observers(arm, arm, p);
  p.integrator = PlantIntegrator::Rk4;
  p.rk4_substeps = 2;
  const ObserverSimulationResult rk = simulate_observers(arm, arm, p);
  ASSERT_TRUE(cv.ok && rk.ok);
  EXPECT_LT((cv.q - rk.q).cwiseAbs().maxCoeff(), 1e-6);
}

TEST(ObserverSimulation, RejectsInconsistentParameters) {
  const RigidBodyModel arm = two_link();
  ObserverSimulationParameters p = clean(2, Eigen::Vector2d(0.4, 0.8), 0.1);
  auto message = [&](const ObserverSimulationParameters& q) {
    try {
      simulate_observers(arm, arm, q);
    } catch (const Error& e) {
      return std::string(e.what());
    }
    return std::string("<no error>");
  };
  ObserverSimulationParameters q = p;
  q.torque_events.push_back({2, 0.05, 0.01, 1.0});
  EXPECT_NE(message(q).find("joint index 2"), std::string::npos) << message(q);
  q = p;
  q.controller.kp = Eigen::VectorXd::Constant(3, 1.0);
  EXPECT_NE(message(q).find("controller kp"), std::string::npos) << message(q);
  q = p;
  q.reference.start = Eigen::VectorXd::Constant(3, 0.0);
  EXPECT_NE(message(q).find("reference"), std::string::npos) << message(q);
  q = p;
  q.sample_period = 0;
  EXPECT_NE(message(q).find("sample_period"), std::string::npos) << message(q);
  q = p;
  q.sensors.torque_noise = Eigen::VectorXd::Constant(1, -1.0);
  EXPECT_NE(message(q).find("torque_noise"), std::string::npos) << message(q);
  EXPECT_THROW(simulate_observers(arm, medarm_left(), p), Error);
}

// ---- KDL's ChainExternalWrenchEstimator on the same data ----------------------------------------

// Our discrete first-order observer and KDL's estimator (same gain, no friction, exact model,
// no filter) on the signals of one simulated 7-DOF run with a torque step: the same q, q' at
// every sample, and the torque each wants (ours the mean of the ZOH sides at t_k, KDL's
// explicit Euler step the torque applied over the sample).
//
// Tolerance. Both discretise r' = K (tau_ext - r) from the same samples, differently: ours
// integrates the observer ODE exactly over each sample (pole exp(-K T)) with the trapezoid
// integral of beta; KDL takes an explicit Euler step with the previous r (pole 1 - K T), its
// C^T q' as D' q' - C q' with D' a backward difference. For a step of height A the two step
// responses differ by at most A (K T / 2e) (exp(-a k) - (1 - a)^k <= a / (2e) for a = K T):
// 0.046 N m for A = 5 N m at K = 50/s, 1 kHz. During the motion the Euler-versus-trapezoid
// beta integral differs by ~T/2 |d beta/dt| (~0.01 N m here) and the D' difference by O(T).
// Hence: |r_ours - r_KDL| <= A K T / (2e) + 0.03 N m on every sample, and both within 1 % of
// the step once settled.
TEST(ObserverSimulation, FirstOrderObserverAgreesWithKdlExternalWrenchEstimator) {
  const RigidBodyModel arm = medarm_left();
  ASSERT_EQ(arm.dof(), 7);
  KdlComparisonScenario scenario = kdl_comparison_scenario();
  scenario.parameters.rel_tol = 1e-8;
  scenario.parameters.abs_tol = 1e-10;
  const double A = scenario.step;
  const ObserverSimulationResult r = simulate_observers(arm, arm, scenario.parameters);
  ASSERT_TRUE(r.ok) << r.message;

  const KDL::Chain chain =
      kdl_dynamic_chain(examples_file("robots/medarm/medarm.urdf"), "left_mount", "left_tool");
  ASSERT_EQ(kdl_joint_names(chain), arm.chain().joint_names());
  const Eigen::MatrixXd r_kdl =
      kdl_external_torque_replay(chain, arm.gravity(), scenario.observer_gain, r);
  const double bound = A * scenario.observer_gain * 1e-3 / (2 * std::exp(1.0)) + 0.03;
  double worst = 0, worst_settled = 0;
  long worst_k = 0;
  for (long k = 1; k < r.t.size(); ++k) {
    const double d = (r.r_discrete[0].col(k) - r_kdl.col(k)).cwiseAbs().maxCoeff();
    if (d > worst) worst_k = k;
    worst = std::max(worst, d);
    if (r.t[k] > scenario.step_time + 0.2) {
      worst_settled = std::max(worst_settled, d);
      ASSERT_NEAR(r_kdl(3, k), A, 0.01 * A) << "t = " << r.t[k];
      ASSERT_NEAR(r.r_discrete[0](3, k), A, 0.01 * A) << "t = " << r.t[k];
    }
  }
  std::cout << "KDL ChainExternalWrenchEstimator vs our first-order observer, 7 DOF, 5 N m step: "
            << "max |difference| " << worst << " N m (bound " << bound << "), settled "
            << worst_settled << " N m (worst at t = " << r.t[worst_k] << " s)\n";
  EXPECT_LT(worst, bound);
}

}  // namespace
}  // namespace trajcal::test
