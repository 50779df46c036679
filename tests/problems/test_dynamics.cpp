// Rigid-body dynamics (problems/dynamics.cpp): RNEA, CRBA, the Christoffel Coriolis matrix,
// gravity, friction, forward dynamics, energy and the O(n) momentum terms.
//  * against KDL (ChainIdSolver_RNE, ChainDynParam) on medarm's left arm, the two-link arm,
//    Baxter's and YuMi's left arms (when ../shared is there), 200 random states each. The KDL
//    chains (tests/support kdl_dynamic_chain) get their inertias from urdfdom the way
//    kdl_parser does it, plus the links hanging off the chain on fixed joints (the medarm head,
//    Baxter's fingers), folded in with KDL's own RigidBodyInertia transform.
//  * closed-form 2-link planar arm (Spong's D, C, G);
//  * properties: D symmetric positive definite, D' - 2C skew, C equals the Christoffel symbols
//    of finite-difference dD/dq, C q' = RNEA velocity terms, G = dV/dq, T = q'^T D q' / 2,
//    forward(inverse(q'')) = q'', energy conserved over 10 s of CVODE integration;
//  * friction law, model copies, error messages, no allocation (per-call costs are measured in
//    benches/, never in tests).
#include <cvode/cvode.h>
#include <gtest/gtest.h>
#include <nvector/nvector_serial.h>
#include <sunlinsol/sunlinsol_dense.h>
#include <sunmatrix/sunmatrix_dense.h>

#include <Eigen/Eigenvalues>
#include <cmath>
#include <iostream>
#include <kdl/chaindynparam.hpp>
#include <kdl/chainidsolver_recursive_newton_euler.hpp>
#include <limits>
#include <memory>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "problems/dynamics.hpp"
#include "problems/error.hpp"
#include "problems/robot.hpp"
#include "tests/support/allocation_counter.hpp"
#include "tests/support/kdl_from_urdf.hpp"
#include "tests/support/temp_dir.hpp"
#include "tests/support/test_support.hpp"

namespace trajcal::test {
namespace {

bool contains(const std::string& haystack, const std::string& needle) {
  return haystack.find(needle) != std::string::npos;
}

double max_abs(const Eigen::MatrixXd& m) {
  return m.size() == 0 ? 0.0 : m.cwiseAbs().maxCoeff();
}

// ---- the arms -----------------------------------------------------------------------------------

struct ArmCase {
  std::string label;
  std::string robot;  // bundled robot name, or a path inside ../shared
  bool shared = false;
  std::string base, tip;  // chain frames (URDF links)
  std::string urdf;       // inside examples/ (bundled) or ../shared
};

void PrintTo(const ArmCase& c, std::ostream* os) {
  *os << c.label;
}

std::vector<ArmCase> arm_cases() {
  return {
      {"medarm_left", "medarm", false, "base", "left_tool", "robots/medarm/medarm.urdf"},
      {"two_link", "two-link-arm", false, "base", "tool", "robots/two-link-arm.urdf"},
      {"baxter_left", "robots/baxter/baxter.urdf", true, "base", "left_gripper",
       "robots/baxter/baxter.urdf"},
      {"yumi_left", "robots/yumi/yumi.urdf", true, "yumi_body", "gripper_l_base",
       "robots/yumi/yumi.urdf"},
  };
}

std::optional<std::string> urdf_path(const ArmCase& c) {
  if (c.shared) return shared_file(c.urdf);
  return examples_file(c.urdf);
}

struct Arm {
  Robot robot;
  std::shared_ptr<RigidBodyModel> model;
};

// nullopt when an external robot is missing.
std::optional<Arm> load_arm(const ArmCase& c) {
  std::string name = c.robot;
  if (c.shared) {
    const auto path = shared_file(c.robot);
    if (!path) return std::nullopt;
    name = *path;
  }
  Arm arm;
  arm.robot = load_robot(name);
  arm.model = std::make_shared<RigidBodyModel>(*arm.robot.model, c.base, c.tip);
  return arm;
}

struct RandomState {
  Eigen::VectorXd q, qd, qdd;
};

RandomState random_state(const RigidBodyModel& model, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> vel(-2.0, 2.0), acc(-5.0, 5.0);
  RandomState s;
  s.q = random_configuration(model.chain().lower_limits(), model.chain().upper_limits(), rng);
  s.qd.resize(model.dof());
  s.qdd.resize(model.dof());
  for (int i = 0; i < model.dof(); ++i) {
    s.qd[i] = vel(rng);
    s.qdd[i] = acc(rng);
  }
  return s;
}

KDL::JntArray to_kdl(const Eigen::VectorXd& v) {
  KDL::JntArray a(v.size());
  a.data = v;
  return a;
}

class DynamicsVsKdl : public ::testing::TestWithParam<ArmCase> {};

TEST_P(DynamicsVsKdl, InverseDynamicsMassCoriolisGravityMatchKdl) {
  const ArmCase& c = GetParam();
  const std::optional<Arm> arm = load_arm(c);
  if (!arm) GTEST_SKIP() << "../shared not found (" << shared_dir() << "/" << c.robot << ")";
  const RigidBodyModel& model = *arm->model;
  const int n = model.dof();
  const KDL::Chain kdl = kdl_dynamic_chain(*urdf_path(c), c.base, c.tip);
  ASSERT_EQ(model.chain().joint_names(), kdl_joint_names(kdl));
  const KDL::Vector g(model.gravity().x(), model.gravity().y(), model.gravity().z());
  KDL::ChainIdSolver_RNE rne(kdl, g);
  KDL::ChainDynParam dyn(kdl, g);
  const KDL::Wrenches no_wrench(kdl.getNrOfSegments(), KDL::Wrench::Zero());

  RigidBodyData data(model);
  Eigen::VectorXd tau(n), G(n), Cqd(n);
  Eigen::MatrixXd D(n, n), C(n, n);
  KDL::JntArray tau_kdl(n), G_kdl(n), Cqd_kdl(n);
  KDL::JntSpaceInertiaMatrix D_kdl(n);
  std::mt19937_64 rng(7);
  double worst_tau = 0, worst_D = 0, worst_C = 0, worst_G = 0;
  for (int s = 0; s < 200; ++s) {
    const RandomState st = random_state(model, rng);
    const KDL::JntArray q = to_kdl(st.q), qd = to_kdl(st.qd), qdd = to_kdl(st.qdd);
    ASSERT_GE(rne.CartToJnt(q, qd, qdd, no_wrench, tau_kdl), 0);
    ASSERT_GE(dyn.JntToMass(q, D_kdl), 0);
    ASSERT_GE(dyn.JntToCoriolis(q, qd, Cqd_kdl), 0);
    ASSERT_GE(dyn.JntToGravity(q, G_kdl), 0);

    inverse_dynamics(model, data, st.q, st.qd, st.qdd, tau);
    mass_matrix(model, data, st.q, D);
    coriolis_matrix(model, data, st.q, st.qd, C);
    gravity_torque(model, data, st.q, G);
    Cqd = C * st.qd;
    // Absolute 1e-10 for unit-size values, relative beyond (Baxter's torques reach ~100 N m).
    auto err = [](const Eigen::VectorXd& ours, const Eigen::VectorXd& ref) {
      return max_abs(ours - ref) / std::max(1.0, max_abs(ref));
    };
    const double e_tau = err(tau, tau_kdl.data), e_C = err(Cqd, Cqd_kdl.data),
                 e_G = err(G, G_kdl.data);
    const double e_D = max_abs(D - D_kdl.data) / std::max(1.0, max_abs(D_kdl.data));
    worst_tau = std::max(worst_tau, e_tau);
    worst_D = std::max(worst_D, e_D);
    worst_C = std::max(worst_C, e_C);
    worst_G = std::max(worst_G, e_G);
    ASSERT_LE(e_tau, 1e-10) << "sample " << s << "\nours " << tau.transpose() << "\nkdl  "
                            << tau_kdl.data.transpose();
    ASSERT_LE(e_D, 1e-10) << "sample " << s << "\nours\n" << D << "\nkdl\n" << D_kdl.data;
    ASSERT_LE(e_C, 1e-10) << "sample " << s;
    ASSERT_LE(e_G, 1e-10) << "sample " << s;
  }
  std::cout << c.label << " (" << n << " joints): worst relative difference to KDL: tau "
            << worst_tau << ", D " << worst_D << ", C q' " << worst_C << ", G " << worst_G << "\n";
}

INSTANTIATE_TEST_SUITE_P(Arms, DynamicsVsKdl, ::testing::ValuesIn(arm_cases()),
                         [](const auto& info) { return info.param.label; });

// ---- properties ---------------------------------------------------------------------------------

class DynamicsProperties : public ::testing::TestWithParam<ArmCase> {
 protected:
  void SetUp() override {
    arm_ = load_arm(GetParam());
    if (!arm_) GTEST_SKIP() << "../shared not found (" << shared_dir() << ")";
  }
  const RigidBodyModel& model() const { return *arm_->model; }
  std::optional<Arm> arm_;
};

TEST_P(DynamicsProperties, MassMatrixSymmetricPositiveDefinite) {
  const int n = model().dof();
  RigidBodyData data(model());
  Eigen::MatrixXd D(n, n);
  std::mt19937_64 rng(1);
  for (int s = 0; s < 200; ++s) {
    const RandomState st = random_state(model(), rng);
    mass_matrix(model(), data, st.q, D);
    ASSERT_EQ(max_abs(D - D.transpose()), 0.0);
    const double lmin = Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd>(D).eigenvalues()[0];
    ASSERT_GT(lmin, 0.0) << "sample " << s;
  }
}

// D(q + h q') - D(q - h q') / 2h = D' along the motion; D' - 2C must be skew-symmetric.
TEST_P(DynamicsProperties, DDotMinusTwoCIsSkewSymmetric) {
  const int n = model().dof();
  RigidBodyData data(model());
  Eigen::MatrixXd Dp(n, n), Dm(n, n), C(n, n);
  std::mt19937_64 rng(2);
  const double h = 1e-6;
  double worst = 0;
  for (int s = 0; s < 100; ++s) {
    const RandomState st = random_state(model(), rng);
    mass_matrix(model(), data, st.q + h * st.qd, Dp);
    mass_matrix(model(), data, st.q - h * st.qd, Dm);
    coriolis_matrix(model(), data, st.q, st.qd, C);
    const Eigen::MatrixXd N = (Dp - Dm) / (2 * h) - 2 * C;
    const double e = max_abs(N + N.transpose()) / std::max(1.0, max_abs(C));
    worst = std::max(worst, e);
    ASSERT_LE(e, 1e-7) << "sample " << s;
  }
  std::cout << GetParam().label << ": max |N + N^T| / max(1, |C|) = " << worst << "\n";
}

// C_ij = sum_k 1/2 (dD_ij/dq_k + dD_ik/dq_j - dD_jk/dq_i) q'_k with dD/dq by central differences:
// the skew property alone does not pin C down, this does.
TEST_P(DynamicsProperties, CoriolisMatrixIsTheChristoffelOne) {
  const int n = model().dof();
  RigidBodyData data(model());
  Eigen::MatrixXd Dp(n, n), Dm(n, n), C(n, n);
  std::vector<Eigen::MatrixXd> dD(n);
  std::mt19937_64 rng(3);
  const double h = 1e-6;
  for (int s = 0; s < 30; ++s) {
    const RandomState st = random_state(model(), rng);
    for (int k = 0; k < n; ++k) {
      Eigen::VectorXd qp = st.q, qm = st.q;
      qp[k] += h;
      qm[k] -= h;
      mass_matrix(model(), data, qp, Dp);
      mass_matrix(model(), data, qm, Dm);
      dD[k] = (Dp - Dm) / (2 * h);
    }
    Eigen::MatrixXd C_fd = Eigen::MatrixXd::Zero(n, n);
    for (int i = 0; i < n; ++i)
      for (int j = 0; j < n; ++j)
        for (int k = 0; k < n; ++k)
          C_fd(i, j) += 0.5 * (dD[k](i, j) + dD[j](i, k) - dD[i](j, k)) * st.qd[k];
    coriolis_matrix(model(), data, st.q, st.qd, C);
    ASSERT_LE(max_abs(C - C_fd), 1e-7 * std::max(1.0, max_abs(C))) << "sample " << s << "\n"
                                                                   << C << "\nfd\n"
                                                                   << C_fd;
  }
}

TEST_P(DynamicsProperties, CoriolisTimesVelocityIsTheRneaVelocityTerm) {
  const int n = model().dof();
  RigidBodyData data(model());
  Eigen::MatrixXd C(n, n);
  Eigen::VectorXd bias(n), G(n);
  const Eigen::VectorXd zero = Eigen::VectorXd::Zero(n);
  std::mt19937_64 rng(4);
  for (int s = 0; s < 200; ++s) {
    const RandomState st = random_state(model(), rng);
    inverse_dynamics(model(), data, st.q, st.qd, zero, bias);
    gravity_torque(model(), data, st.q, G);
    coriolis_matrix(model(), data, st.q, st.qd, C);
    ASSERT_LE(max_abs(C * st.qd - (bias - G)), 1e-10 * std::max(1.0, max_abs(bias)));
  }
}

TEST_P(DynamicsProperties, InverseDynamicsIsMassCoriolisGravity) {
  const int n = model().dof();
  RigidBodyData data(model());
  Eigen::MatrixXd D(n, n), C(n, n);
  Eigen::VectorXd tau(n), G(n);
  std::mt19937_64 rng(5);
  for (int s = 0; s < 200; ++s) {
    const RandomState st = random_state(model(), rng);
    inverse_dynamics(model(), data, st.q, st.qd, st.qdd, tau);
    mass_matrix(model(), data, st.q, D);
    coriolis_matrix(model(), data, st.q, st.qd, C);
    gravity_torque(model(), data, st.q, G);
    ASSERT_LE(max_abs(D * st.qdd + C * st.qd + G - tau), 1e-10 * std::max(1.0, max_abs(tau)));
  }
}

TEST_P(DynamicsProperties, MomentumTermsMatchTheMatrices) {
  const int n = model().dof();
  RigidBodyData data(model());
  Eigen::MatrixXd D(n, n), C(n, n);
  Eigen::VectorXd G(n), P(n), ct(n), G2(n);
  std::mt19937_64 rng(6);
  for (int s = 0; s < 200; ++s) {
    const RandomState st = random_state(model(), rng);
    mass_matrix(model(), data, st.q, D);
    coriolis_matrix(model(), data, st.q, st.qd, C);
    gravity_torque(model(), data, st.q, G);
    momentum_terms(model(), data, st.q, st.qd, P, ct, G2);
    const Eigen::VectorXd P_ref = D * st.qd, ct_ref = C.transpose() * st.qd;
    ASSERT_LE(max_abs(P - P_ref), 1e-12 * std::max(1.0, max_abs(P_ref)));
    ASSERT_LE(max_abs(ct - ct_ref), 1e-10 * std::max(1.0, max_abs(ct_ref)));
    ASSERT_LE(max_abs(G2 - G), 1e-12 * std::max(1.0, max_abs(G)));
  }
}

TEST_P(DynamicsProperties, GravityIsTheGradientOfThePotential) {
  const int n = model().dof();
  RigidBodyData data(model());
  Eigen::VectorXd G(n);
  const Eigen::VectorXd zero = Eigen::VectorXd::Zero(n);
  std::mt19937_64 rng(8);
  const double h = 1e-6;
  for (int s = 0; s < 100; ++s) {
    const RandomState st = random_state(model(), rng);
    gravity_torque(model(), data, st.q, G);
    for (int k = 0; k < n; ++k) {
      Eigen::VectorXd qp = st.q, qm = st.q;
      qp[k] += h;
      qm[k] -= h;
      const double dV = (mechanical_energy(model(), data, qp, zero) -
                         mechanical_energy(model(), data, qm, zero)) /
                        (2 * h);
      ASSERT_NEAR(G[k], dV, 1e-6 * std::max(1.0, std::abs(G[k]))) << "joint " << k;
    }
  }
}

TEST_P(DynamicsProperties, KineticEnergyIsHalfQdDQd) {
  const int n = model().dof();
  RigidBodyData data(model());
  Eigen::MatrixXd D(n, n);
  const Eigen::VectorXd zero = Eigen::VectorXd::Zero(n);
  std::mt19937_64 rng(9);
  for (int s = 0; s < 100; ++s) {
    const RandomState st = random_state(model(), rng);
    mass_matrix(model(), data, st.q, D);
    const double T = mechanical_energy(model(), data, st.q, st.qd) -
                     mechanical_energy(model(), data, st.q, zero);
    const double T_ref = 0.5 * st.qd.dot(D * st.qd);
    ASSERT_NEAR(T, T_ref, 1e-11 * std::max(1.0, std::abs(T_ref)));
  }
}

TEST_P(DynamicsProperties, ForwardDynamicsInvertsInverseDynamics) {
  const int n = model().dof();
  std::vector<JointFriction> friction(n);
  for (int i = 0; i < n; ++i) {
    friction[i].coulomb = 0.5 + 0.1 * i;
    friction[i].viscous = 0.2;
    friction[i].stribeck = i % 2 ? 1.0 : 0.0;
    friction[i].stribeck_velocity = 0.05;
    friction[i].smoothing_velocity = 0.01;
  }
  const RigidBodyModel with_f = model().with_friction(friction);
  RigidBodyData data(model());
  Eigen::VectorXd tau(n), qdd(n), tau_f(n), tau_ext(n);
  const Eigen::VectorXd none;
  std::mt19937_64 rng(10);
  std::uniform_real_distribution<double> ext(-3, 3);
  for (int s = 0; s < 200; ++s) {
    const RandomState st = random_state(model(), rng);
    inverse_dynamics(model(), data, st.q, st.qd, st.qdd, tau);
    forward_dynamics(model(), data, st.q, st.qd, tau, none, qdd);
    const double tol = 1e-9 * std::max(1.0, max_abs(st.qdd));
    ASSERT_LE(max_abs(qdd - st.qdd), tol) << "sample " << s;
    // With friction and an external torque: D q'' + C q' + G + tau_f = tau + tau_ext.
    for (int i = 0; i < n; ++i) tau_ext[i] = ext(rng);
    friction_torque(with_f, st.qd, tau_f);
    const Eigen::VectorXd tau_motor = tau + tau_f - tau_ext;
    forward_dynamics(with_f, data, st.q, st.qd, tau_motor, tau_ext, qdd);
    ASSERT_LE(max_abs(qdd - st.qdd), tol) << "sample " << s;
    // qdd may alias tau.
    Eigen::VectorXd inout = tau;
    forward_dynamics(model(), data, st.q, st.qd, inout, none, inout);
    ASSERT_LE(max_abs(inout - st.qdd), tol);
  }
}

TEST_P(DynamicsProperties, ScaledMassesScaleEveryTerm) {
  const int n = model().dof();
  const RigidBodyModel heavy = model().with_scaled_masses(1.1);
  RigidBodyData data(model());
  Eigen::MatrixXd D(n, n), D2(n, n), C(n, n), C2(n, n);
  Eigen::VectorXd G(n), G2(n);
  std::mt19937_64 rng(11);
  for (int s = 0; s < 50; ++s) {
    const RandomState st = random_state(model(), rng);
    mass_matrix(model(), data, st.q, D);
    mass_matrix(heavy, data, st.q, D2);
    coriolis_matrix(model(), data, st.q, st.qd, C);
    coriolis_matrix(heavy, data, st.q, st.qd, C2);
    gravity_torque(model(), data, st.q, G);
    gravity_torque(heavy, data, st.q, G2);
    ASSERT_LE(max_abs(D2 - 1.1 * D), 1e-12 * max_abs(D));
    ASSERT_LE(max_abs(C2 - 1.1 * C), 1e-12 * std::max(1.0, max_abs(C)));
    ASSERT_LE(max_abs(G2 - 1.1 * G), 1e-12 * std::max(1.0, max_abs(G)));
  }
  for (size_t i = 0; i < heavy.bodies().size(); ++i) {
    EXPECT_DOUBLE_EQ(heavy.bodies()[i].mass, 1.1 * model().bodies()[i].mass);
    EXPECT_EQ(heavy.bodies()[i].com, model().bodies()[i].com);
  }
}

TEST_P(DynamicsProperties, GravityFollowsTheGravityVector) {
  const int n = model().dof();
  const RigidBodyModel none = model().with_gravity(Eigen::Vector3d::Zero());
  const RigidBodyModel doubled = model().with_gravity(2 * model().gravity());
  RigidBodyData data(model());
  Eigen::VectorXd G(n), G0(n), G2(n);
  std::mt19937_64 rng(12);
  const RandomState st = random_state(model(), rng);
  gravity_torque(model(), data, st.q, G);
  gravity_torque(none, data, st.q, G0);
  gravity_torque(doubled, data, st.q, G2);
  EXPECT_EQ(max_abs(G0), 0.0);
  EXPECT_LE(max_abs(G2 - 2 * G), 1e-12 * std::max(1.0, max_abs(G)));
}

INSTANTIATE_TEST_SUITE_P(Arms, DynamicsProperties, ::testing::ValuesIn(arm_cases()),
                         [](const auto& info) { return info.param.label; });

// ---- closed form: the planar two-link arm ------------------------------------------------------

// Spong, Hutchinson & Vidyasagar, Robot Modeling and Control, Sec. 7.4 (angles from the
// horizontal, positive up; links are rods with COM at mid-link).
TEST(TwoLinkArm, MatchesTheClosedForm) {
  const Robot robot = load_robot("two-link-arm");
  const NamedChain* arm = robot.find_chain("arm");
  ASSERT_NE(arm, nullptr);
  const RigidBodyModel model(*robot.model, arm->chain.base_frame(), arm->chain.tip_frame());
  ASSERT_EQ(model.dof(), 2);
  EXPECT_EQ(model.chain().tip_frame(), "tool");
  const double m1 = 2.0, m2 = 1.5, l1 = 0.5, lc1 = 0.25, lc2 = 0.25, g = 9.81;
  const double I1 = m1 * 0.25 / 12, I2 = m2 * 0.25 / 12;
  EXPECT_DOUBLE_EQ(model.bodies()[0].mass, m1);
  EXPECT_DOUBLE_EQ(model.bodies()[1].mass, m2);
  RigidBodyData data(model);
  Eigen::MatrixXd D(2, 2), C(2, 2);
  Eigen::VectorXd G(2);
  std::mt19937_64 rng(13);
  for (int s = 0; s < 100; ++s) {
    const RandomState st = random_state(model, rng);
    const double c1 = std::cos(st.q[0]), c2 = std::cos(st.q[1]), s2 = std::sin(st.q[1]);
    const double c12 = std::cos(st.q[0] + st.q[1]);
    Eigen::Matrix2d D_ref, C_ref;
    D_ref(0, 0) = m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2 + 2 * l1 * lc2 * c2) + I1 + I2;
    D_ref(0, 1) = D_ref(1, 0) = m2 * (lc2 * lc2 + l1 * lc2 * c2) + I2;
    D_ref(1, 1) = m2 * lc2 * lc2 + I2;
    const double h = -m2 * l1 * lc2 * s2;
    C_ref << h * st.qd[1], h * (st.qd[0] + st.qd[1]), -h * st.qd[0], 0;
    const Eigen::Vector2d G_ref((m1 * lc1 + m2 * l1) * g * c1 + m2 * lc2 * g * c12,
                                m2 * lc2 * g * c12);
    mass_matrix(model, data, st.q, D);
    coriolis_matrix(model, data, st.q, st.qd, C);
    gravity_torque(model, data, st.q, G);
    ASSERT_LE(max_abs(D - D_ref), 1e-14);
    ASSERT_LE(max_abs(C - C_ref), 1e-13);
    ASSERT_LE(max_abs(G - G_ref), 1e-13);
  }
}

// ---- body assembly ------------------------------------------------------------------------------

TEST(RigidBodyModel, FixedChildrenAndSideBranchesAreMerged) {
  const Robot medarm = load_robot("medarm");
  const RigidBodyModel left(*medarm.model, "base", "left_tool");
  ASSERT_EQ(left.dof(), 8);
  // torso_yaw carries the torso and the head (fixed), not the right arm (moving joints).
  EXPECT_DOUBLE_EQ(left.bodies()[0].mass, 20.0 + 2.0);
  // joint 7 carries link7 and the tool (fixed, beyond the wrist frame).
  EXPECT_DOUBLE_EQ(left.bodies()[7].mass, 0.5 + 0.2);
  double total = 0;
  for (const RigidBody& b : left.bodies()) total += b.mass;
  EXPECT_NEAR(total, 22.0 + 3.5 + 3.5 + 3.0 + 2.2 + 1.8 + 0.8 + 0.5 + 0.2, 1e-12);
  // From the torso on, the torso is the (irrelevant) base.
  const RigidBodyModel arm(*medarm.model, "torso", "left_tool");
  EXPECT_EQ(arm.dof(), 7);
  EXPECT_DOUBLE_EQ(arm.bodies()[0].mass, 3.5);
  // Moving the tip frame does not change the bodies: everything rigidly attached counts.
  const RigidBodyModel to_wrist(*medarm.model, "torso", "left_wrist");
  EXPECT_DOUBLE_EQ(to_wrist.bodies()[6].mass, 0.7);
}

TEST(RigidBodyModel, CompositeBodyOfPointMasses) {
  // Two point masses on one moving link (one via a fixed joint with a rotated origin): mass,
  // COM and inertia about the COM of the pair, in the joint frame.
  const char* urdf = R"(<?xml version="1.0"?>
<robot name="pm">
  <link name="base"/>
  <joint name="j" type="revolute">
    <parent link="base"/><child link="a"/><axis xyz="1 0 0"/>
    <limit lower="-1" upper="1" velocity="1" effort="1"/>
  </joint>
  <link name="a">
    <inertial><origin xyz="0 0.1 0"/><mass value="1"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
  <joint name="f" type="fixed">
    <parent link="a"/><child link="b"/><origin xyz="0 0 0.3" rpy="0 0 1.0"/>
  </joint>
  <link name="b">
    <inertial><origin xyz="0 0 0.1"/><mass value="3"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
</robot>)";
  TempDir dir;
  const Robot robot = load_robot(dir.write("pm.urdf", urdf));
  const RigidBodyModel model(*robot.model, "base", "b");
  ASSERT_EQ(model.dof(), 1);
  // Points in link a's frame: (0, 0.1, 0) kg 1 and (0, 0, 0.4) kg 3. The segment frame has the
  // joint axis (x of link a) as z; to_link is link a's orientation in it.
  const Eigen::Matrix3d& Q = model.chain().segments()[0].to_link;
  const Eigen::Vector3d p1 = Q * Eigen::Vector3d(0, 0.1, 0), p2 = Q * Eigen::Vector3d(0, 0, 0.4);
  const Eigen::Vector3d com = (1 * p1 + 3 * p2) / 4;
  Eigen::Matrix3d I = Eigen::Matrix3d::Zero();
  for (const auto& [m, p] : {std::pair<double, Eigen::Vector3d>{1, p1}, {3, p2}}) {
    const Eigen::Vector3d r = p - com;
    I += m * (r.squaredNorm() * Eigen::Matrix3d::Identity() - r * r.transpose());
  }
  const RigidBody& b = model.bodies()[0];
  EXPECT_DOUBLE_EQ(b.mass, 4.0);
  EXPECT_LE((b.com - com).norm(), 1e-15);
  EXPECT_LE((b.inertia - I).cwiseAbs().maxCoeff(), 1e-15);
  // D = inertia about the joint axis (x of link a): 1 * 0.1^2 + 3 * 0.4^2.
  RigidBodyData data(model);
  Eigen::MatrixXd D(1, 1);
  mass_matrix(model, data, Eigen::VectorXd::Constant(1, 0.3), D);
  EXPECT_NEAR(D(0, 0), 0.01 + 3 * 0.16, 1e-15);
}

TEST(RigidBodyModel, FromBodies) {
  const Robot robot = load_robot("two-link-arm");
  const RigidBodyModel urdf_model(*robot.model, "base", "tool");
  const RigidBodyModel copy(urdf_model.chain(), urdf_model.bodies());
  RigidBodyData data(copy);
  Eigen::MatrixXd D1(2, 2), D2(2, 2);
  const Eigen::Vector2d q(0.3, -0.7);
  mass_matrix(urdf_model, data, q, D1);
  mass_matrix(copy, data, q, D2);
  EXPECT_EQ(D1, D2);
  std::vector<RigidBody> bodies = urdf_model.bodies();
  bodies[1].mass = 3.0;
  const RigidBodyModel heavier(urdf_model.chain(), bodies);
  EXPECT_DOUBLE_EQ(heavier.bodies()[1].mass, 3.0);
  EXPECT_EQ(heavier.friction().size(), 2u);
  EXPECT_EQ(heavier.gravity(), Eigen::Vector3d(0, 0, -9.81));
}

// ---- friction -----------------------------------------------------------------------------------

double friction_at(const JointFriction& f, double v) {
  const Robot robot = load_robot("two-link-arm");
  const RigidBodyModel model =
      RigidBodyModel(*robot.model, "base", "tool").with_friction({f, JointFriction{}});
  Eigen::VectorXd tau_f(2);
  friction_torque(model, Eigen::Vector2d(v, 0.0), tau_f);
  EXPECT_EQ(tau_f[1], 0.0);
  return tau_f[0];
}

TEST(Friction, CoulombLevelAndViscousSlope) {
  JointFriction f;
  f.coulomb = 2.0;
  f.smoothing_velocity = 1e-3;
  EXPECT_NEAR(friction_at(f, 1.0), 2.0, 1e-15);
  EXPECT_NEAR(friction_at(f, -0.5), -2.0, 1e-15);
  EXPECT_EQ(friction_at(f, 0.0), 0.0);
  EXPECT_NEAR(friction_at(f, 1e-3), 2.0 * std::tanh(1.0), 1e-15);  // smoothed sign
  f.coulomb = 0.0;
  f.viscous = 0.5;
  EXPECT_DOUBLE_EQ(friction_at(f, 2.0), 1.0);
  EXPECT_DOUBLE_EQ(friction_at(f, -3.0), -1.5);
  f.coulomb = 1.0;
  EXPECT_NEAR(friction_at(f, 2.0) - friction_at(f, 1.0), 0.5, 1e-14);
}

TEST(Friction, StribeckPeakDecaysToCoulomb) {
  JointFriction f;
  f.coulomb = 1.0;
  f.stribeck = 3.0;
  f.stribeck_velocity = 0.1;
  f.smoothing_velocity = 1e-5;
  const double v = 1e-3;  // >> v_eps, << vs: close to the breakaway level
  EXPECT_NEAR(friction_at(f, v), (1.0 + 2.0 * std::exp(-1e-4)) * std::tanh(100.0), 1e-14);
  EXPECT_GT(friction_at(f, v), 2.99);
  EXPECT_NEAR(friction_at(f, 0.1), 1.0 + 2.0 * std::exp(-1.0), 1e-14);
  EXPECT_NEAR(friction_at(f, 1.0), 1.0, 1e-12);  // exp(-100)
  // Decreasing from the peak to the Coulomb level.
  double last = friction_at(f, 1e-3);
  for (double w = 2e-3; w < 1.0; w *= 1.5) {
    const double now = friction_at(f, w);
    EXPECT_LT(now, last) << w;
    last = now;
  }
  f.viscous = 0.3;
  EXPECT_NEAR(friction_at(f, 1.0), 1.3, 1e-12);
}

TEST(Friction, OddInVelocity) {
  JointFriction f;
  f.coulomb = 0.7;
  f.viscous = 0.2;
  f.stribeck = 1.1;
  f.stribeck_velocity = 0.05;
  f.smoothing_velocity = 0.01;
  std::mt19937_64 rng(14);
  std::uniform_real_distribution<double> vel(-3, 3);
  for (int s = 0; s < 100; ++s) {
    const double v = vel(rng);
    EXPECT_EQ(friction_at(f, -v), -friction_at(f, v));
  }
  EXPECT_EQ(friction_at(f, 0.0), 0.0);
}

TEST(Friction, HardSignWithoutSmoothing) {
  JointFriction f;
  f.coulomb = 1.5;
  f.smoothing_velocity = 0.0;
  EXPECT_EQ(friction_at(f, 1e-9), 1.5);
  EXPECT_EQ(friction_at(f, -1e-9), -1.5);
  EXPECT_EQ(friction_at(f, 0.0), 0.0);
}

TEST(Friction, DefaultIsNone) {
  EXPECT_EQ(friction_at(JointFriction{}, 1.7), 0.0);
}

// ---- errors -------------------------------------------------------------------------------------

const char* kOneJoint = R"(<?xml version="1.0"?>
<robot name="one">
  <link name="base"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" velocity="1" effort="1"/>
  </joint>
  <link name="l1">
    <inertial><origin xyz="0.1 0 0"/><mass value="1"/>
      <inertia ixx="INERTIA" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="f" type="fixed"><parent link="l1"/><child link="tip"/></joint>
  <link name="tip"/>
</robot>)";

Model one_joint(const std::string& ixx) {
  std::string xml = kOneJoint;
  xml.replace(xml.find("INERTIA"), 7, ixx);
  TempDir dir;
  return *load_robot(dir.write("one.urdf", xml)).model;
}

TEST(DynamicsErrors, BadFramesAndChains) {
  const Robot medarm = load_robot("medarm");
  const Model& m = *medarm.model;
  std::string msg = error_message_of([&] { RigidBodyModel(m, "base", "no_such_frame"); });
  EXPECT_TRUE(contains(msg, "no_such_frame")) << msg;
  msg = error_message_of([&] { RigidBodyModel(m, "left_link7", "left_tool"); });
  EXPECT_TRUE(contains(msg, "no moving joints")) << msg;
  msg = error_message_of([&] { RigidBodyModel(m, "left_tool", "base"); });
  EXPECT_FALSE(contains(msg, "<no exception>")) << msg;
  const Robot seed = load_robot("seed-arm");  // a DH table: no inertials at all
  msg = error_message_of([&] { RigidBodyModel(*seed.model, "base", "link7"); });
  EXPECT_TRUE(contains(msg, "no link of the chain has an inertial")) << msg;
  EXPECT_TRUE(contains(msg, "base -> link7")) << msg;
  msg = error_message_of(
      [&] { RigidBodyModel(m, "base", "left_tool", Eigen::Vector3d(0, NAN, -9.81)); });
  EXPECT_TRUE(contains(msg, "gravity")) << msg;
}

TEST(DynamicsErrors, BadInertials) {
  EXPECT_NO_THROW(RigidBodyModel(one_joint("0.01"), "base", "tip"));
  std::string msg = error_message_of([&] { RigidBodyModel(one_joint("-0.01"), "base", "tip"); });
  EXPECT_TRUE(contains(msg, "'l1'")) << msg;
  EXPECT_TRUE(contains(msg, "positive semi-definite")) << msg;
  msg = error_message_of([&] { RigidBodyModel(one_joint("0.05"), "base", "tip"); });
  EXPECT_TRUE(contains(msg, "'l1'")) << msg;
  EXPECT_TRUE(contains(msg, "triangle inequality")) << msg;

  // A negative mass (the URDF loader rejects it already; a built Model can carry one).
  ModelBuilder builder("neg");
  builder.add_link("base");
  Link& l1 = builder.add_link("heavy_link");
  l1.has_inertial = true;
  l1.inertial.mass = -2.0;
  l1.inertial.inertia = 0.01 * Eigen::Matrix3d::Identity();
  Joint& j = builder.add_joint("j1", JointType::Revolute, "base", "heavy_link");
  j.limits.lower = -1;
  j.limits.upper = 1;
  const Model neg = builder.build();
  msg = error_message_of([&] { RigidBodyModel(neg, "base", "heavy_link"); });
  EXPECT_TRUE(contains(msg, "'heavy_link'")) << msg;
  EXPECT_TRUE(contains(msg, "negative mass")) << msg;

  const RigidBodyModel good(one_joint("0.01"), "base", "tip");
  std::vector<RigidBody> bodies = good.bodies();
  bodies[0].mass = -1;
  msg = error_message_of([&] { RigidBodyModel(good.chain(), bodies); });
  EXPECT_TRUE(contains(msg, "negative mass")) << msg;
  EXPECT_TRUE(contains(msg, "'j1'")) << msg;
  msg = error_message_of([&] { RigidBodyModel(good.chain(), {}); });
  EXPECT_TRUE(contains(msg, "0 bodies for 1 joints")) << msg;
}

TEST(DynamicsErrors, BadCopiesAndSizes) {
  const RigidBodyModel model(one_joint("0.01"), "base", "tip");
  std::string msg = error_message_of([&] { model.with_friction({}); });
  EXPECT_TRUE(contains(msg, "0 entries for 1 joints")) << msg;
  JointFriction f;
  f.viscous = -1;
  msg = error_message_of([&] { model.with_friction({f}); });
  EXPECT_TRUE(contains(msg, "viscous")) << msg;
  EXPECT_TRUE(contains(msg, "'j1'")) << msg;
  f = JointFriction{};
  f.stribeck = 1;
  f.stribeck_velocity = 0;
  msg = error_message_of([&] { model.with_friction({f}); });
  EXPECT_TRUE(contains(msg, "stribeck_velocity")) << msg;
  for (double bad : {0.0, -1.0, std::numeric_limits<double>::quiet_NaN()}) {
    msg = error_message_of([&] { model.with_scaled_masses(bad); });
    EXPECT_TRUE(contains(msg, "factor")) << msg;
  }
  msg = error_message_of([&] { model.with_gravity(Eigen::Vector3d(INFINITY, 0, 0)); });
  EXPECT_TRUE(contains(msg, "gravity")) << msg;

  RigidBodyData data(model);
  Eigen::VectorXd tau(1);
  const Eigen::VectorXd two = Eigen::VectorXd::Zero(2), one = Eigen::VectorXd::Zero(1);
  msg = error_message_of([&] { inverse_dynamics(model, data, two, one, one, tau); });
  EXPECT_TRUE(contains(msg, "inverse_dynamics: q has 2 entries")) << msg;
  msg = error_message_of([&] { forward_dynamics(model, data, one, one, one, two, tau); });
  EXPECT_TRUE(contains(msg, "tau_ext")) << msg;
  Eigen::MatrixXd D(2, 2);
  msg = error_message_of([&] { mass_matrix(model, data, one, D); });
  EXPECT_TRUE(contains(msg, "mass_matrix")) << msg;
}

TEST(DynamicsErrors, SingularMassMatrixGivesNaN) {
  // A massless last link: D is singular; forward dynamics says so with NaN.
  const RigidBodyModel model(one_joint("0.01"), "base", "tip");
  std::vector<RigidBody> bodies(1);
  const RigidBodyModel massless(model.chain(), bodies);
  RigidBodyData data(massless);
  Eigen::VectorXd qdd(1);
  const Eigen::VectorXd z = Eigen::VectorXd::Zero(1);
  forward_dynamics(massless, data, z, z, z, Eigen::VectorXd(), qdd);
  EXPECT_TRUE(std::isnan(qdd[0]));
}

// ---- energy conservation under CVODE -----------------------------------------------------------

struct FreeMotion {
  const RigidBodyModel* model;
  RigidBodyData* data;
  Eigen::VectorXd zero, none;
};

int free_motion_rhs(sunrealtype, N_Vector y, N_Vector ydot, void* user) {
  auto* sys = static_cast<FreeMotion*>(user);
  const int n = sys->model->dof();
  const Eigen::Map<const Eigen::VectorXd> Y(N_VGetArrayPointer(y), 2 * n);
  Eigen::Map<Eigen::VectorXd> Yd(N_VGetArrayPointer(ydot), 2 * n);
  Yd.head(n) = Y.tail(n);
  forward_dynamics(*sys->model, *sys->data, Y.head(n), Y.tail(n), sys->zero, sys->none, Yd.tail(n));
  return Yd.allFinite() ? 0 : -1;
}

// Integrates free motion (tau = 0, no friction) for `duration` s; returns max |E(t) - E(0)| over
// samples every 10 ms, and the initial energy / largest kinetic energy.
struct EnergyRun {
  double drift = 0, energy0 = 0, max_kinetic = 0;
  long steps = 0;
};

EnergyRun integrate_free_motion(const RigidBodyModel& model, const Eigen::VectorXd& q0,
                                const Eigen::VectorXd& qd0, double duration) {
  const int n = model.dof();
  RigidBodyData data(model);
  FreeMotion sys{&model, &data, Eigen::VectorXd::Zero(n), Eigen::VectorXd()};
  SUNContext ctx = nullptr;
  EXPECT_EQ(SUNContext_Create(nullptr, &ctx), 0);
  N_Vector y = N_VNew_Serial(2 * n, ctx);
  Eigen::Map<Eigen::VectorXd> Y(N_VGetArrayPointer(y), 2 * n);
  Y << q0, qd0;
  void* cvode = CVodeCreate(CV_BDF, ctx);
  EXPECT_EQ(CVodeInit(cvode, free_motion_rhs, 0.0, y), CV_SUCCESS);
  EXPECT_EQ(CVodeSStolerances(cvode, 1e-12, 1e-12), CV_SUCCESS);
  EXPECT_EQ(CVodeSetUserData(cvode, &sys), CV_SUCCESS);
  EXPECT_EQ(CVodeSetMaxNumSteps(cvode, 10000000), CV_SUCCESS);
  SUNMatrix A = SUNDenseMatrix(2 * n, 2 * n, ctx);
  SUNLinearSolver LS = SUNLinSol_Dense(y, A, ctx);
  EXPECT_EQ(CVodeSetLinearSolver(cvode, LS, A), CV_SUCCESS);

  const Eigen::VectorXd zero = Eigen::VectorXd::Zero(n);
  EnergyRun run;
  run.energy0 = mechanical_energy(model, data, q0, qd0);
  sunrealtype t = 0;
  for (int k = 1; k <= static_cast<int>(std::lround(duration / 0.01)); ++k) {
    const int flag = CVode(cvode, 0.01 * k, y, &t, CV_NORMAL);
    EXPECT_GE(flag, 0) << "CVode at t = " << t;
    if (flag < 0) break;
    const double E = mechanical_energy(model, data, Y.head(n), Y.tail(n));
    run.max_kinetic =
        std::max(run.max_kinetic, E - mechanical_energy(model, data, Y.head(n), zero));
    run.drift = std::max(run.drift, std::abs(E - run.energy0));
  }
  CVodeGetNumSteps(cvode, &run.steps);
  CVodeFree(&cvode);
  SUNLinSolFree(LS);
  SUNMatDestroy(A);
  N_VDestroy(y);
  SUNContext_Free(&ctx);
  return run;
}

void expect_energy_conserved(const std::string& label, const RigidBodyModel& model,
                             const Eigen::VectorXd& q0, const Eigen::VectorXd& qd0) {
  const EnergyRun run = integrate_free_motion(model, q0, qd0, 10.0);
  // Relative to the energy that moves around: the kinetic energy's peak (the potential's zero
  // is arbitrary, so |E(0)| would flatter a robot standing high above its base frame).
  const double relative = run.drift / run.max_kinetic;
  std::cout << label << ": 10 s free motion, " << run.steps
            << " CVODE steps, E(0) = " << run.energy0 << " J, max kinetic " << run.max_kinetic
            << " J, max |E - E(0)| = " << run.drift << " J (" << relative << " relative)\n";
  EXPECT_GT(run.max_kinetic, 1.0);
  EXPECT_LE(relative, 1e-8);
}

TEST(EnergyConservation, TwoLinkArm) {
  const Robot robot = load_robot("two-link-arm");
  const RigidBodyModel model(*robot.model, "base", "tool");
  expect_energy_conserved("two-link arm", model, Eigen::Vector2d(0.3, 0.8),
                          Eigen::Vector2d(1.0, -2.0));
}

TEST(EnergyConservation, MedarmLeftArm) {
  const Robot robot = load_robot("medarm");
  const NamedChain* left = robot.find_chain("left_arm");
  ASSERT_NE(left, nullptr);
  const RigidBodyModel model(*robot.model, left->chain.base_frame(), left->chain.tip_frame());
  Eigen::VectorXd q0(8), qd0(8);
  q0 << 0.2, 0.3, -0.5, 0.4, -0.8, 0.6, 0.5, -0.3;
  qd0 << 0.3, -1.0, 0.5, 1.0, -0.5, 1.5, -1.0, 2.0;
  expect_energy_conserved("medarm left_arm", model, q0, qd0);
}

// ---- no allocation ----------------------------------------------------------------------

using DynamicsNoAllocation = NoAllocationTest;

TEST_F(DynamicsNoAllocation, EveryFunction) {
  expect_counters_work();
  const Robot robot = load_robot("medarm");
  std::vector<JointFriction> friction(8);
  for (JointFriction& f : friction) {
    f.coulomb = 0.5;
    f.viscous = 0.1;
    f.stribeck = 0.8;
  }
  const RigidBodyModel model =
      RigidBodyModel(*robot.model, "base", "left_tool").with_friction(friction);
  const int n = model.dof();
  RigidBodyData data(model);
  std::mt19937_64 rng(15);
  std::vector<RandomState> states;
  for (int i = 0; i < 16; ++i) states.push_back(random_state(model, rng));
  Eigen::VectorXd tau(n), out(n), out2(n), out3(n);
  const Eigen::VectorXd ext = Eigen::VectorXd::Constant(n, 0.5), none;
  Eigen::MatrixXd M(n, n);
  double sink = 0;
  auto st = [&](int i) -> const RandomState& { return states[i % states.size()]; };
  expect_no_allocation("inverse_dynamics", [&](int i) {
    inverse_dynamics(model, data, st(i).q, st(i).qd, st(i).qdd, tau);
    sink += tau[0];
  });
  expect_no_allocation("mass_matrix", [&](int i) {
    mass_matrix(model, data, st(i).q, M);
    sink += M(0, 0);
  });
  expect_no_allocation("mass_matrix into data.D", [&](int i) {
    mass_matrix(model, data, st(i).q, data.D);
    sink += data.D(0, 0);
  });
  expect_no_allocation("coriolis_matrix", [&](int i) {
    coriolis_matrix(model, data, st(i).q, st(i).qd, data.C);
    sink += data.C(0, 1);
  });
  expect_no_allocation("gravity_torque", [&](int i) {
    gravity_torque(model, data, st(i).q, out);
    sink += out[1];
  });
  expect_no_allocation("friction_torque", [&](int i) {
    friction_torque(model, st(i).qd, out);
    sink += out[1];
  });
  expect_no_allocation("forward_dynamics", [&](int i) {
    forward_dynamics(model, data, st(i).q, st(i).qd, tau, none, out);
    sink += out[2];
  });
  expect_no_allocation("forward_dynamics with tau_ext", [&](int i) {
    forward_dynamics(model, data, st(i).q, st(i).qd, tau, ext, out);
    sink += out[2];
  });
  expect_no_allocation("mechanical_energy",
                       [&](int i) { sink += mechanical_energy(model, data, st(i).q, st(i).qd); });
  expect_no_allocation("momentum_terms", [&](int i) {
    momentum_terms(model, data, st(i).q, st(i).qd, out, out2, out3);
    sink += out[0] + out2[1] + out3[2];
  });
  EXPECT_TRUE(std::isfinite(sink));
}

}  // namespace
}  // namespace trajcal::test
