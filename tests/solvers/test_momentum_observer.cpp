// Generalized-momentum collision observers (solvers/momentum_observer.hpp): transfer functions
// (step responses to a known external torque on a simulated arm), zero residual in free motion
// without acceleration, friction compensation, the improved observer against Eq. 18 (overshoot,
// response times, noise), variable damping, parameter validation, no allocation.
#include "solvers/momentum_observer.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <iostream>
#include <random>
#include <vector>

#include "problems/error.hpp"
#include "problems/urdf_loader.hpp"
#include "tests/support/allocation_counter.hpp"
#include "tests/support/test_support.hpp"

namespace trajcal {
namespace {

using Eigen::VectorXd;
using Kind = MomentumObserverKind;

// The paper's 2-DOF arm stand-in: planar, both joints about y, gravity along -z acts.
const char* kTwoLinkUrdf = R"(<?xml version="1.0"?>
<robot name="observer_two_link">
  <link name="base"/>
  <link name="link1">
    <inertial>
      <origin xyz="0.25 0 0.01" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.045" iyz="0" izz="0.044"/>
    </inertial>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0.2 0.01 0" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.0015" ixy="0.0001" ixz="0" iyy="0.025" iyz="0" izz="0.024"/>
    </inertial>
  </link>
  <link name="tip"/>
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.1" upper="3.1" effort="100" velocity="5"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.1" upper="3.1" effort="100" velocity="5"/>
  </joint>
  <joint name="tip_joint" type="fixed">
    <parent link="link2"/>
    <child link="tip"/>
    <origin xyz="0.4 0 0" rpy="0 0 0"/>
  </joint>
</robot>)";

RigidBodyModel two_link_arm() {
  return RigidBodyModel(load_urdf_string(kTwoLinkUrdf, "observer_two_link"), "base", "tip");
}

// 4 DOF with a prismatic joint, a fixed joint between moving ones, tilted axes and full
// inertia tensors: exercises every branch of the O(n) momentum recursion.
const char* kMixedUrdf = R"(<?xml version="1.0"?>
<robot name="observer_mixed">
  <link name="base"/>
  <link name="a">
    <inertial>
      <origin xyz="0.05 0.02 0.1" rpy="0.1 0.2 0.3"/>
      <mass value="3.0"/>
      <inertia ixx="0.03" ixy="0.002" ixz="-0.001" iyy="0.025" iyz="0.003" izz="0.02"/>
    </inertial>
  </link>
  <link name="b">
    <inertial>
      <origin xyz="0.1 -0.03 0.02" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.004" ixy="0" ixz="0.0005" iyy="0.006" iyz="0" izz="0.005"/>
    </inertial>
  </link>
  <link name="b_fixed">
    <inertial>
      <origin xyz="0 0.05 0" rpy="0 0 0"/>
      <mass value="0.4"/>
      <inertia ixx="0.0004" ixy="0" ixz="0" iyy="0.0003" iyz="0" izz="0.0005"/>
    </inertial>
  </link>
  <link name="c">
    <inertial>
      <origin xyz="0.12 0.01 -0.02" rpy="0.3 -0.2 0.1"/>
      <mass value="0.9"/>
      <inertia ixx="0.002" ixy="0.0001" ixz="0" iyy="0.003" iyz="-0.0002" izz="0.0025"/>
    </inertial>
  </link>
  <link name="d">
    <inertial>
      <origin xyz="0.05 0 0.03" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.0008" ixy="0" ixz="0" iyy="0.0009" iyz="0" izz="0.0007"/>
    </inertial>
  </link>
  <link name="tip"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="a"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="100" velocity="5"/>
  </joint>
  <joint name="j2" type="prismatic">
    <parent link="a"/><child link="b"/>
    <origin xyz="0.1 0 0.3" rpy="0.2 0 0.4"/><axis xyz="1 0 0"/>
    <limit lower="-0.5" upper="0.5" effort="100" velocity="1"/>
  </joint>
  <joint name="jf" type="fixed">
    <parent link="b"/><child link="b_fixed"/>
    <origin xyz="0.2 0 0" rpy="0 0.5 0"/>
  </joint>
  <joint name="j3" type="revolute">
    <parent link="b_fixed"/><child link="c"/>
    <origin xyz="0 0.1 0" rpy="0.3 0 0"/><axis xyz="0.36 0.48 0.8"/>
    <limit lower="-3" upper="3" effort="100" velocity="5"/>
  </joint>
  <joint name="j4" type="continuous">
    <parent link="c"/><child link="d"/>
    <origin xyz="0.25 0 0" rpy="0 0 0.2"/><axis xyz="0 1 0"/>
  </joint>
  <joint name="tip_joint" type="fixed">
    <parent link="d"/><child link="tip"/>
    <origin xyz="0.1 0 0" rpy="0 0 0"/>
  </joint>
</robot>)";

RigidBodyModel mixed_chain() {
  return RigidBodyModel(load_urdf_string(kMixedUrdf, "observer_mixed"), "base", "tip");
}

// 7 DOF: the medarm's left arm (torso -> left tool).
RigidBodyModel medarm_left_arm() {
  return RigidBodyModel(load_urdf_file(test::examples_file("robots/medarm/medarm.urdf")), "torso",
                        "left_tool");
}

MomentumObserverParameters params(Kind kind, double gain_k, double k1, double k2) {
  MomentumObserverParameters p;
  p.kind = kind;
  p.gain_k = VectorXd::Constant(1, gain_k);
  p.k1 = VectorXd::Constant(1, k1);
  p.k2 = VectorXd::Constant(1, k2);
  p.variable_damping = false;
  return p;
}

// One gain set and its transfer function.
struct GainCase {
  const char* label;
  Kind kind;
  double gain_k, k1, k2;
};

std::vector<GainCase> gain_cases() {
  return {
      {"first-order K=50", Kind::FirstOrder, 50.0, 0.0, 0.0},
      {"first-order K=120", Kind::FirstOrder, 120.0, 0.0, 0.0},
      {"eq18 underdamped", Kind::SecondOrder, 0.0, 2500.0, 0.02},
      {"eq18 overdamped", Kind::SecondOrder, 0.0, 900.0, 0.1},
      {"eq18 critical", Kind::SecondOrder, 0.0, 2500.0, 0.04},
      {"improved underdamped", Kind::Improved, 30.0, 2500.0, 0.02},
      {"improved critical (w/(s+w))", Kind::Improved, 50.0, 2500.0, 0.02},
      {"improved overdamped", Kind::Improved, 40.0, 1600.0, 0.06},
  };
}

// Fixed-step RK4 of y' = f(t, y).
using Rhs = std::function<void(double, const VectorXd&, VectorXd&)>;
void rk4_step(const Rhs& f, double t, double h, VectorXd& y) {
  VectorXd k1(y.size()), k2(y.size()), k3(y.size()), k4(y.size());
  f(t, y, k1);
  f(t + h / 2, y + h / 2 * k1, k2);
  f(t + h / 2, y + h / 2 * k2, k3);
  f(t + h, y + h * k3, k4);
  y += h / 6 * (k1 + 2 * k2 + 2 * k3 + k4);
}

// ---------------------------------------------------------------------------------------
// Analytic step responses vs an independent integration of the transfer functions.

TEST(MomentumObserverStepResponse, MatchesIntegratedTransferFunctions) {
  for (const GainCase& c : gain_cases()) {
    SCOPED_TRACE(c.label);
    // Controllable canonical form of (b1 s + b0) / (s^2 + a1 s + a0), unit step input.
    double b1 = 0, b0 = 0, a1 = 0, a0 = 0;
    VectorXd y(2);
    y.setZero();
    Rhs f;
    if (c.kind == Kind::FirstOrder) {
      f = [&](double, const VectorXd& x, VectorXd& dx) {
        dx[0] = c.gain_k * (1.0 - x[0]);
        dx[1] = 0;
      };
    } else {
      b1 = c.kind == Kind::Improved ? c.gain_k : 0.0;
      b0 = c.k1;
      a1 = b1 + c.k1 * c.k2;
      a0 = c.k1;
      f = [&](double, const VectorXd& x, VectorXd& dx) {
        dx[0] = x[1];
        dx[1] = -a0 * x[0] - a1 * x[1] + 1.0;
      };
    }
    const double h = 1e-5;
    double max_err = 0;
    for (int k = 1; k <= 40000; ++k) {
      rk4_step(f, (k - 1) * h, h, y);
      const double out = c.kind == Kind::FirstOrder ? y[0] : b0 * y[0] + b1 * y[1];
      const double ref = momentum_observer_step_response(c.kind, c.gain_k, c.k1, c.k2, k * h);
      max_err = std::max(max_err, std::abs(out - ref));
    }
    EXPECT_LT(max_err, 1e-9);
    EXPECT_EQ(momentum_observer_step_response(c.kind, c.gain_k, c.k1, c.k2, -1e-3), 0.0);
    EXPECT_NEAR(momentum_observer_step_response(c.kind, c.gain_k, c.k1, c.k2, 20.0), 1.0, 1e-9);
  }
}

// ---------------------------------------------------------------------------------------
// Step of a known external torque on joint 2 of the two-link arm, held at rest by
// tau = G(q) - tau_ext: the plant (simulated) stays still and every observer sees exactly
// the step.

struct StepSetup {
  RigidBodyModel model = two_link_arm();
  RigidBodyData data{model};
  VectorXd q0 = (VectorXd(2) << 0.4, -0.8).finished();
  VectorXd zero = VectorXd::Zero(2);
  VectorXd tau_ext = (VectorXd(2) << 0.0, 5.0).finished();
  VectorXd G = VectorXd::Zero(2);
  VectorXd tau_hold = VectorXd::Zero(2);  // G - tau_ext
  StepSetup() {
    gravity_torque(model, data, q0, G);
    tau_hold = G - tau_ext;
  }
};

// Plant + one continuous observer integrated together by RK4; r at every `record` steps.
std::vector<VectorXd> simulate_step_continuous(StepSetup& s, MomentumObserver& obs, double h,
                                               int steps, int record) {
  const int n = 2, m = obs.state_size();
  VectorXd y(2 * n + m);
  y << s.q0, s.zero, VectorXd::Zero(m);
  obs.initial_state(s.q0, s.zero, y.data() + 2 * n);
  VectorXd qdd(n);
  Rhs f = [&](double, const VectorXd& x, VectorXd& dx) {
    const VectorXd q = x.head(n), qd = x.segment(n, n);
    forward_dynamics(s.model, s.data, q, qd, s.tau_hold, s.tau_ext, qdd);
    dx.head(n) = qd;
    dx.segment(n, n) = qdd;
    obs.derivative(q, qd, s.tau_hold, x.data() + 2 * n, dx.data() + 2 * n);
  };
  std::vector<VectorXd> out;
  VectorXd r(n);
  for (int k = 1; k <= steps; ++k) {
    rk4_step(f, (k - 1) * h, h, y);
    if (k % record == 0) {
      obs.residual(y.head(n), y.segment(n, n), y.data() + 2 * n, r);
      out.push_back(r);
    }
  }
  EXPECT_LT((y.head(n) - s.q0).norm(), 1e-12) << "the held arm moved";
  EXPECT_LT(y.segment(n, n).norm(), 1e-12) << "the held arm moved";
  return out;
}

TEST(MomentumObserverStep, ContinuousRhsMatchesTransferFunction) {
  StepSetup s;
  for (const GainCase& c : gain_cases()) {
    SCOPED_TRACE(c.label);
    MomentumObserver obs(s.model, params(c.kind, c.gain_k, c.k1, c.k2));
    const double h = 1e-5;
    const std::vector<VectorXd> r = simulate_step_continuous(s, obs, h, 40000, 10);
    double max_rel = 0, max_joint1 = 0;
    for (size_t k = 0; k < r.size(); ++k) {
      const double t = (k + 1) * 10 * h;
      const double ref = momentum_observer_step_response(c.kind, c.gain_k, c.k1, c.k2, t);
      max_rel = std::max(max_rel, std::abs(r[k][1] / s.tau_ext[1] - ref));
      max_joint1 = std::max(max_joint1, std::abs(r[k][0]));
    }
    EXPECT_LT(max_rel, 1e-6);
    EXPECT_LT(max_joint1, 1e-9) << "joint 1 carries no external torque";
  }
}

TEST(MomentumObserverStep, DiscreteUpdateMatchesTransferFunction) {
  StepSetup s;
  const double dt = 1e-3;
  for (const GainCase& c : gain_cases()) {
    SCOPED_TRACE(c.label);
    MomentumObserver obs(s.model, params(c.kind, c.gain_k, c.k1, c.k2));
    // (a) reset without torque: the first sample integrates beta_1 alone, so the step acts
    //     over the whole first sample: r_k = tau_ext y(t_k) exactly (exact discretisation).
    obs.reset(s.q0, s.zero);
    double max_exact = 0;
    for (int k = 1; k <= 400; ++k) {
      const VectorXd& r = obs.update(s.q0, s.zero, s.tau_hold, dt);
      const double ref = momentum_observer_step_response(c.kind, c.gain_k, c.k1, c.k2, k * dt);
      max_exact = std::max(max_exact, std::abs(r[1] / s.tau_ext[1] - ref));
      ASSERT_LT(std::abs(r[0]), 1e-9);
    }
    EXPECT_LT(max_exact, 1e-9);
    // (b) reset with the torque before the step (tau = G): the trapezoid puts half of the
    //     step into the first sample: r_k = tau_ext (y(t_k) + y(t_k - dt)) / 2, which differs
    //     from the step response centred half a sample early by ~ y'' dt^2 / 8 (1e-3 for these
    //     gains; (K dt)^2 / 8 = 1.8e-3 for K = 120/s).
    obs.reset(s.q0, s.zero, s.G);
    double max_average = 0, max_shifted = 0;
    for (int k = 1; k <= 400; ++k) {
      const VectorXd& r = obs.update(s.q0, s.zero, s.tau_hold, dt);
      const double y0 = momentum_observer_step_response(c.kind, c.gain_k, c.k1, c.k2, k * dt);
      const double y1 = momentum_observer_step_response(c.kind, c.gain_k, c.k1, c.k2, (k - 1) * dt);
      const double yh =
          momentum_observer_step_response(c.kind, c.gain_k, c.k1, c.k2, (k - 0.5) * dt);
      max_average = std::max(max_average, std::abs(r[1] / s.tau_ext[1] - 0.5 * (y0 + y1)));
      max_shifted = std::max(max_shifted, std::abs(r[1] / s.tau_ext[1] - yh));
    }
    EXPECT_LT(max_average, 1e-9);
    EXPECT_LT(max_shifted, c.gain_k > 100 ? 2e-3 : 1e-3);
  }
}

TEST(MomentumObserverStep, FirstOrderReachesHalfAtLn2OverK) {
  StepSetup s;
  const double dt = 1e-3;
  for (double k_gain : {20.0, 50.0, 120.0}) {
    MomentumObserver obs(s.model, params(Kind::FirstOrder, k_gain, 0, 0));
    obs.reset(s.q0, s.zero);
    double t_half = -1;
    for (int k = 1; k <= 1000 && t_half < 0; ++k) {
      if (obs.update(s.q0, s.zero, s.tau_hold, dt)[1] >= 0.5 * s.tau_ext[1]) t_half = k * dt;
    }
    EXPECT_NEAR(t_half, std::log(2.0) / k_gain, dt) << "K = " << k_gain;
  }
}

// ---------------------------------------------------------------------------------------
// Free motion (no contact): plant with friction under a PD + gravity tracking controller,
// integrated by RK4 together with every continuous observer (exact model, friction
// compensated); the discrete observers run on 1 kHz samples of the same motion.

struct FreeMotionResult {
  std::vector<double> max_continuous;  // per observer, max |r| over the run
  std::vector<double> max_discrete;
  double max_friction = 0;          // max |tau_f| seen
  double friction_correlation = 0;  // sum r . tau_f of the uncompensated observer
  double max_uncompensated = 0;     // max |r| of the uncompensated first-order observer
};

FreeMotionResult run_free_motion(const RigidBodyModel& plant, double duration) {
  const int n = plant.dof();
  RigidBodyData pdata(plant), cdata(plant);
  std::vector<MomentumObserverParameters> ps = {
      default_momentum_observer_parameters(Kind::FirstOrder),
      default_momentum_observer_parameters(Kind::SecondOrder),
      default_momentum_observer_parameters(Kind::Improved),
      params(Kind::Improved, 30.0, 2500.0, 0.02)};
  std::vector<MomentumObserver> cont, disc;
  for (const auto& p : ps) {
    cont.emplace_back(plant, p);
    disc.emplace_back(plant, p);
  }
  MomentumObserverParameters unc = params(Kind::FirstOrder, 200.0, 0, 0);
  unc.friction_compensation = false;
  cont.emplace_back(plant, unc);
  const int nobs = static_cast<int>(cont.size());

  VectorXd q0(n), amp(n), freq(n);
  for (int i = 0; i < n; ++i) {
    q0[i] = 0.3 * std::cos(1.3 * i + 0.2);
    amp[i] = 0.5 + 0.1 * i;
    freq[i] = 0.7 + 0.23 * i;
  }
  auto reference = [&](double t, VectorXd& qr, VectorXd& qdr, VectorXd& qddr) {
    for (int i = 0; i < n; ++i) {
      const double w = 2 * M_PI * freq[i];
      qr[i] = q0[i] + amp[i] * std::sin(w * t);
      qdr[i] = amp[i] * w * std::cos(w * t);
      qddr[i] = -amp[i] * w * w * std::sin(w * t);
    }
  };
  // Computed torque with the exact model (friction included): a non-stiff closed loop.
  VectorXd qr(n), qdr(n), qddr(n), G(n), tf(n), tau(n), qdd(n), none(0);
  Eigen::MatrixXd D(n, n), C(n, n);
  auto controller = [&](double t, const VectorXd& q, const VectorXd& qd, VectorXd& out) {
    reference(t, qr, qdr, qddr);
    mass_matrix(plant, cdata, q, D);
    coriolis_matrix(plant, cdata, q, qd, C);
    gravity_torque(plant, cdata, q, G);
    friction_torque(plant, qd, tf);
    out = D * (qddr + 100.0 * (qr - q) + 20.0 * (qdr - qd)) + C * qd + G + tf;
  };
  std::vector<int> offset(nobs + 1, 2 * n);
  for (int j = 0; j < nobs; ++j) offset[j + 1] = offset[j] + cont[j].state_size();
  VectorXd y(offset[nobs]);
  reference(0.0, qr, qdr, qddr);
  y.head(n) = qr;  // start on the reference (position and velocity)
  y.segment(n, n) = qdr;
  for (int j = 0; j < nobs; ++j)
    cont[j].initial_state(y.head(n), y.segment(n, n), y.data() + offset[j]);
  Rhs f = [&](double t, const VectorXd& x, VectorXd& dx) {
    const VectorXd q = x.head(n), qd = x.segment(n, n);
    controller(t, q, qd, tau);
    forward_dynamics(plant, pdata, q, qd, tau, none, qdd);
    dx.head(n) = qd;
    dx.segment(n, n) = qdd;
    for (int j = 0; j < nobs; ++j)
      cont[j].derivative(q, qd, tau, x.data() + offset[j], dx.data() + offset[j]);
  };
  FreeMotionResult res;
  res.max_continuous.assign(nobs, 0.0);
  res.max_discrete.assign(disc.size(), 0.0);
  VectorXd r(n), tau_f(n);
  const double h = 1e-4;
  const int per_sample = 10;  // 1 kHz
  {
    const VectorXd q = y.head(n), qd = y.segment(n, n);
    controller(0.0, q, qd, tau);
    for (auto& o : disc) o.reset(q, qd, tau);
  }
  const int steps = static_cast<int>(std::lround(duration / h));
  for (int k = 1; k <= steps; ++k) {
    rk4_step(f, (k - 1) * h, h, y);
    const VectorXd q = y.head(n), qd = y.segment(n, n);
    for (int j = 0; j < nobs; ++j) {
      cont[j].residual(q, qd, y.data() + offset[j], r);
      res.max_continuous[j] = std::max(res.max_continuous[j], r.cwiseAbs().maxCoeff());
    }
    friction_torque(plant, qd, tau_f);
    res.max_friction = std::max(res.max_friction, tau_f.cwiseAbs().maxCoeff());
    cont[nobs - 1].residual(q, qd, y.data() + offset[nobs - 1], r);
    res.friction_correlation += r.dot(tau_f);
    res.max_uncompensated = std::max(res.max_uncompensated, r.cwiseAbs().maxCoeff());
    if (k % per_sample == 0) {
      controller(k * h, q, qd, tau);
      for (size_t j = 0; j < disc.size(); ++j) {
        const VectorXd& rd = disc[j].update(q, qd, tau, per_sample * h);
        res.max_discrete[j] = std::max(res.max_discrete[j], rd.cwiseAbs().maxCoeff());
      }
    }
  }
  return res;
}

std::vector<JointFriction> test_friction(int n) {
  std::vector<JointFriction> f(n);
  for (int i = 0; i < n; ++i) {
    f[i].coulomb = 0.4 + 0.1 * i;
    f[i].viscous = 0.3;
    f[i].smoothing_velocity = 0.05;
  }
  return f;
}

void expect_free_motion_residual_zero(const RigidBodyModel& plant, const char* label) {
  SCOPED_TRACE(label);
  const FreeMotionResult res = run_free_motion(plant, 2.0);
  const char* names[] = {"first-order", "second-order", "improved (variable damping)",
                         "improved K=30", "first-order, no friction compensation"};
  for (size_t j = 0; j + 1 < res.max_continuous.size(); ++j) {
    EXPECT_LT(res.max_continuous[j], 1e-6) << names[j] << " (continuous)";
    EXPECT_LT(res.max_discrete[j], 5e-3) << names[j] << " (discrete, 1 kHz)";
    std::cout << "[ free motion ] " << label << " " << names[j]
              << ": max |r| continuous = " << res.max_continuous[j]
              << " N m, discrete 1 kHz = " << res.max_discrete[j] << " N m\n";
  }
  // Without friction compensation the first-order residual shows -tau_f (the friction acts
  // like an external torque opposing the motion).
  EXPECT_GT(res.max_friction, 0.3);
  EXPECT_GT(res.max_uncompensated, 0.5 * res.max_friction);
  EXPECT_LT(res.friction_correlation, 0.0);
}

TEST(MomentumObserverFreeMotion, ResidualStaysZeroTwoLink) {
  const RigidBodyModel plant = two_link_arm().with_friction(test_friction(2));
  expect_free_motion_residual_zero(plant, "two-link");
}

TEST(MomentumObserverFreeMotion, ResidualStaysZeroSevenDof) {
  const RigidBodyModel plant = medarm_left_arm().with_friction(test_friction(7));
  ASSERT_EQ(plant.dof(), 7);
  expect_free_motion_residual_zero(plant, "medarm left arm");
}

// ---------------------------------------------------------------------------------------
// Improved observer (Eq. 20) vs Eq. 18 for the same K1, K2: overshoot and response times of a
// 5 N m step on joint 2, at 1 kHz (discrete update, reset without torque so the step acts
// from t = 0).

struct StepMetrics {
  double overshoot = 0;                 // (max r - tau_ext) / tau_ext
  double t10 = -1, t50 = -1, t90 = -1;  // first crossing [s], linear interpolation
  double settling = 0;                  // last exit from the +-2 % band [s]
};

StepMetrics step_metrics(const std::vector<double>& r, double dt, double amplitude) {
  StepMetrics m;
  double peak = 0;
  double prev = 0;
  for (size_t k = 0; k < r.size(); ++k) {
    const double t = (k + 1) * dt, x = r[k] / amplitude;
    peak = std::max(peak, x);
    const double levels[3] = {0.1, 0.5, 0.9};
    double* crossings[3] = {&m.t10, &m.t50, &m.t90};
    for (int j = 0; j < 3; ++j) {
      if (*crossings[j] < 0 && x >= levels[j])
        *crossings[j] = t - dt * (x - levels[j]) / (x - prev);
    }
    if (std::abs(x - 1.0) > 0.02) m.settling = t;
    prev = x;
  }
  m.overshoot = peak - 1.0;
  return m;
}

std::vector<double> discrete_step(const MomentumObserverParameters& p, double seconds) {
  StepSetup s;
  MomentumObserver obs(s.model, p);
  obs.reset(s.q0, s.zero);
  std::vector<double> r;
  const double dt = 1e-3;
  for (int k = 1; k <= static_cast<int>(seconds / dt + 0.5); ++k)
    r.push_back(obs.update(s.q0, s.zero, s.tau_hold, dt)[1]);
  return r;
}

void print_metrics(const char* label, const StepMetrics& m) {
  std::cout << "[ step 5 Nm ] " << label << ": overshoot " << 100 * m.overshoot << " %, t10 "
            << 1e3 * m.t10 << " ms, t50 " << 1e3 * m.t50 << " ms, t90 " << 1e3 * m.t90
            << " ms, settling (2 %) " << 1e3 * m.settling << " ms\n";
}

TEST(MomentumObserverComparison, ImprovedHasLessOvershootAndRespondsFaster) {
  const double dt = 1e-3;
  const MomentumObserverParameters eq18 = default_momentum_observer_parameters(Kind::SecondOrder);
  MomentumObserverParameters improved = default_momentum_observer_parameters(Kind::Improved);
  ASSERT_TRUE(improved.variable_damping);
  // Same K1 and the same K2 as Eq. 18 ...
  ASSERT_EQ(improved.k1[0], eq18.k1[0]);
  MomentumObserverParameters improved_const = improved;
  improved_const.variable_damping = false;
  improved_const.k2 = eq18.k2;
  // ... and K2 of Eq. 18 inside the variable-damping range.
  ASSERT_LE(improved.k2_min[0], eq18.k2[0]);
  ASSERT_GE(improved.k2_max[0], eq18.k2[0]);

  const StepMetrics a = step_metrics(discrete_step(eq18, 0.6), dt, 5.0);
  const StepMetrics b = step_metrics(discrete_step(improved_const, 0.6), dt, 5.0);
  const StepMetrics c = step_metrics(discrete_step(improved, 0.6), dt, 5.0);
  print_metrics("eq18 (K1 2500, K2 0.02)", a);
  print_metrics("improved, constant K2 0.02, K 50", b);
  print_metrics("improved, variable K2 0.01..0.1, K 50", c);

  // Eq. 18 at damping ratio 0.5: 16.3 % overshoot (exp(-pi zeta / sqrt(1 - zeta^2))).
  EXPECT_NEAR(a.overshoot, std::exp(-M_PI * 0.5 / std::sqrt(0.75)), 1e-3);
  // Constant K2: r/tau_ext = 50 / (s + 50): no overshoot, 10 % / 50 % several times sooner,
  // settles in half the time; its 90 % point is a little later (Eq. 18 gets there by
  // overshooting).
  EXPECT_LT(b.overshoot, 1e-3);
  EXPECT_LT(b.t10, 0.3 * a.t10);
  EXPECT_LT(b.t50, 0.6 * a.t50);
  EXPECT_LT(b.settling, 0.6 * a.settling);
  EXPECT_NEAR(b.t50, std::log(2.0) / 50.0, 1e-4);
  // Variable damping: overshoot roughly halved and every response time shorter.
  EXPECT_LT(c.overshoot, 0.6 * a.overshoot);
  EXPECT_LT(c.t10, 0.3 * a.t10);
  EXPECT_LT(c.t50, 0.6 * a.t50);
  EXPECT_LT(c.t90, 0.8 * a.t90);
  EXPECT_LT(c.settling, 0.7 * a.settling);
}

// The same comparison on the continuous observers (RHS integrated finely): same ordering,
// and the discrete constant-gain responses are the continuous ones.
TEST(MomentumObserverComparison, ContinuousAgreesWithDiscrete) {
  StepSetup s;
  const double h = 1e-5;
  for (Kind kind : {Kind::SecondOrder, Kind::Improved}) {
    const MomentumObserverParameters p = default_momentum_observer_parameters(kind);
    MomentumObserver obs(s.model, p);
    const std::vector<VectorXd> rc = simulate_step_continuous(s, obs, h, 60000, 100);
    const std::vector<double> rd = discrete_step(p, 0.6);
    ASSERT_EQ(rc.size(), rd.size());
    double max_diff = 0;
    for (size_t k = 0; k < rd.size(); ++k)
      max_diff = std::max(max_diff, std::abs(rc[k][1] - rd[k]));
    // Constant gains: exact. Variable damping: K2 held over each sample, O(dt) difference.
    EXPECT_LT(max_diff, kind == Kind::SecondOrder ? 1e-9 : 0.02 * 5.0)
        << momentum_observer_kind_name(kind);
    std::vector<double> rc1;
    for (const VectorXd& r : rc) rc1.push_back(r[1]);
    const StepMetrics mc = step_metrics(rc1, 1e-3, 5.0), md = step_metrics(rd, 1e-3, 5.0);
    EXPECT_NEAR(mc.overshoot, md.overshoot, 0.01);
    EXPECT_NEAR(mc.t50, md.t50, 1e-3);
  }
}

// Variable damping: in free motion with torque noise (no contact) the heavily damped regime
// filters the residual more than Eq. 18 or the constant-K2 improved observer.
TEST(MomentumObserverComparison, VariableDampingRejectsNoise) {
  StepSetup s;
  auto noise_std = [&](const MomentumObserverParameters& p) {
    MomentumObserver obs(s.model, p);
    std::mt19937_64 rng(7);
    std::normal_distribution<double> noise(0.0, 0.5);  // N m, white at 1 kHz
    obs.reset(s.q0, s.zero, s.G);
    VectorXd tau_meas(2);
    double sum = 0, sum2 = 0;
    int count = 0;
    for (int k = 1; k <= 20000; ++k) {
      tau_meas = s.G;
      tau_meas[0] += noise(rng);
      tau_meas[1] += noise(rng);
      const double r = obs.update(s.q0, s.zero, tau_meas, 1e-3)[1];
      if (k > 1000) {
        sum += r;
        sum2 += r * r;
        ++count;
      }
    }
    const double mean = sum / count;
    return std::sqrt(sum2 / count - mean * mean);
  };
  const MomentumObserverParameters eq18 = default_momentum_observer_parameters(Kind::SecondOrder);
  const MomentumObserverParameters improved = default_momentum_observer_parameters(Kind::Improved);
  MomentumObserverParameters improved_const = improved;
  improved_const.variable_damping = false;
  improved_const.k2 = eq18.k2;
  const double s18 = noise_std(eq18), sc = noise_std(improved_const), sv = noise_std(improved);
  std::cout << "[ noise 0.5 Nm ] residual std: eq18 " << s18 << " N m, improved constant K2 " << sc
            << " N m, improved variable K2 " << sv << " N m\n";
  EXPECT_LT(sv, 0.75 * s18);
  EXPECT_LT(sv, 0.75 * sc);
}

TEST(MomentumObserverDamping, LawBetweenMinAndMax) {
  MomentumObserverParameters p = default_momentum_observer_parameters(Kind::Improved);
  p.k2_min = (VectorXd(2) << 0.01, 0.02).finished();
  p.k2_max = VectorXd::Constant(1, 0.1);
  p.damping_threshold = (VectorXd(2) << 0.5, 2.0).finished();
  MomentumObserver obs(two_link_arm(), p);
  VectorXd k2(2);
  obs.damping(VectorXd::Zero(2), k2);
  EXPECT_DOUBLE_EQ(k2[0], 0.1);
  EXPECT_DOUBLE_EQ(k2[1], 0.1);
  obs.damping((VectorXd(2) << -0.5, 2.0).finished(), k2);
  EXPECT_DOUBLE_EQ(k2[0], 0.055);
  EXPECT_DOUBLE_EQ(k2[1], 0.06);
  obs.damping((VectorXd(2) << 500.0, -2000.0).finished(), k2);
  EXPECT_NEAR(k2[0], 0.01, 1e-6);
  EXPECT_NEAR(k2[1], 0.02, 1e-6);
  // Constant damping and the first-order observer.
  MomentumObserver eq18(two_link_arm(), params(Kind::SecondOrder, 0, 2500, 0.03));
  eq18.damping((VectorXd(2) << 0.0, 100.0).finished(), k2);
  EXPECT_DOUBLE_EQ(k2[0], 0.03);
  EXPECT_DOUBLE_EQ(k2[1], 0.03);
  MomentumObserver first(two_link_arm(), params(Kind::FirstOrder, 50, 0, 0));
  first.damping(VectorXd::Ones(2), k2);
  EXPECT_EQ(k2[0], 0.0);
}

// A contact while moving: the improved observer's residual follows the external torque; the
// detection (|r| > 0.5 N m) of a 5 N m step comes within 5 ms.
TEST(MomentumObserverStep, ContactDuringMotionDetected) {
  const RigidBodyModel plant = two_link_arm().with_friction(test_friction(2));
  RigidBodyData pdata(plant);
  MomentumObserver obs(plant, default_momentum_observer_parameters(Kind::Improved));
  VectorXd q = (VectorXd(2) << 0.2, -0.4).finished(), qd = (VectorXd(2) << 0.5, -0.3).finished();
  VectorXd G(2), tau(2), qdd(2), ext = VectorXd::Zero(2);
  const double t_contact = 0.3005;  // between two samples
  const double h = 1e-5, dt = 1e-3;
  auto control = [&](const VectorXd& qq, const VectorXd& vv) {
    gravity_torque(plant, pdata, qq, G);
    tau = G - 8.0 * vv;  // gravity compensation + damping: a slowly decaying motion
  };
  control(q, qd);
  obs.reset(q, qd, tau);
  double t_detect = -1, max_before = 0, r_end = 0;
  VectorXd y(4);
  y << q, qd;
  Rhs f = [&](double t, const VectorXd& x, VectorXd& dx) {
    const VectorXd qq = x.head(2), vv = x.tail(2);
    control(qq, vv);
    ext.setZero();
    if (t >= t_contact) ext[1] = 5.0;
    forward_dynamics(plant, pdata, qq, vv, tau, ext, qdd);
    dx << vv, qdd;
  };
  for (int k = 1; k <= 60000; ++k) {
    // Step exactly at the contact time (split the RK4 step there).
    const double t0 = (k - 1) * h;
    if (t0 < t_contact && t0 + h > t_contact) {
      rk4_step(f, t0, t_contact - t0, y);
      rk4_step(f, t_contact, t0 + h - t_contact, y);
    } else {
      rk4_step(f, t0, h, y);
    }
    if (k % 100 == 0) {
      const double t = k * h;
      const VectorXd qq = y.head(2), vv = y.tail(2);
      control(qq, vv);
      const double r = obs.update(qq, vv, tau, dt)[1];
      if (t < t_contact) max_before = std::max(max_before, std::abs(r));
      if (t > t_contact && t_detect < 0 && std::abs(r) > 0.5) t_detect = t;
      r_end = r;
    }
  }
  EXPECT_LT(max_before, 1e-2);  // discretisation only (trapezoid, friction reversal)
  ASSERT_GT(t_detect, 0);
  EXPECT_LT(t_detect - t_contact, 5e-3);
  EXPECT_NEAR(r_end, 5.0, 0.05);
  std::cout << "[ contact ] improved observer: detection (|r| > 0.5 N m) "
            << 1e3 * (t_detect - t_contact) << " ms after a 5 N m step, r(0.6 s) = " << r_end
            << " N m\n";
}

// ---------------------------------------------------------------------------------------
// Interface details and validation.

TEST(MomentumObserverInterface, KindsStateSizesNames) {
  const RigidBodyModel model = two_link_arm();
  for (const std::string& name : momentum_observer_kind_names()) {
    const Kind kind = parse_momentum_observer_kind(name);
    EXPECT_EQ(momentum_observer_kind_name(kind), name);
    MomentumObserver obs(model, default_momentum_observer_parameters(kind));
    EXPECT_EQ(obs.dof(), 2);
    EXPECT_EQ(obs.state_size(), kind == Kind::FirstOrder ? 2 : 4);
    EXPECT_EQ(std::string(obs.name()), name);
  }
  EXPECT_EQ(parse_momentum_observer_kind("eq18"), Kind::SecondOrder);
  EXPECT_EQ(parse_momentum_observer_kind("eq20"), Kind::Improved);
  try {
    parse_momentum_observer_kind("third-order");
    FAIL() << "no error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("third-order"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("improved"), std::string::npos);
  }
}

TEST(MomentumObserverInterface, InitialStateAndResidual) {
  const RigidBodyModel model = two_link_arm();
  RigidBodyData data(model);
  MomentumObserver obs(model, params(Kind::Improved, 30, 2500, 0.02));
  const VectorXd q = (VectorXd(2) << 0.1, 0.7).finished(),
                 qd = (VectorXd(2) << -0.4, 1.1).finished();
  VectorXd x(4), r(2);
  obs.initial_state(q, qd, x.data());
  Eigen::MatrixXd D(2, 2);
  mass_matrix(model, data, q, D);
  EXPECT_LT((x.head(2) - D * qd).norm(), 1e-14);
  EXPECT_EQ(x.tail(2).norm(), 0.0);
  obs.residual(q, qd, x.data(), r);
  EXPECT_LT(r.norm(), 1e-14);
  // r = z + K (P - P_hat).
  x[0] -= 0.1;
  x[3] = 0.25;
  obs.residual(q, qd, x.data(), r);
  EXPECT_NEAR(r[0], 30 * 0.1, 1e-12);
  EXPECT_NEAR(r[1], 0.25, 1e-12);
  // The derivative with the caller's scratch equals the internal one.
  VectorXd tau = (VectorXd(2) << 3.0, -1.0).finished(), xd1(4), xd2(4);
  obs.derivative(q, qd, tau, x.data(), xd1.data());
  obs.derivative(q, qd, tau, x.data(), xd2.data(), data);
  EXPECT_LT((xd1 - xd2).norm(), 1e-12);
}

// The O(n) recursion of P = D q' and beta = tau - tau_f + C^T q' - G equals the dynamics API.
TEST(MomentumObserverInterface, MomentumTermsMatchDynamicsApi) {
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-1.5, 1.5);
  for (const RigidBodyModel& base_model : {two_link_arm(), medarm_left_arm(), mixed_chain()}) {
    const RigidBodyModel model = base_model.with_friction(test_friction(base_model.dof()));
    const int n = model.dof();
    RigidBodyData data(model);
    MomentumObserver obs(model, default_momentum_observer_parameters(Kind::Improved));
    VectorXd q(n), qd(n), tau(n), P(n), beta(n), G(n), tf(n);
    Eigen::MatrixXd D(n, n), C(n, n);
    double max_p = 0, max_b = 0;
    for (int trial = 0; trial < 50; ++trial) {
      for (int i = 0; i < n; ++i) {
        q[i] = u(rng);
        qd[i] = 2 * u(rng);
        tau[i] = 5 * u(rng);
      }
      if (model.chain().segments()[1].prismatic) q[1] *= 0.3;
      obs.momentum_terms(q, qd, tau, P, beta);
      mass_matrix(model, data, q, D);
      coriolis_matrix(model, data, q, qd, C);
      gravity_torque(model, data, q, G);
      friction_torque(model, qd, tf);
      const VectorXd P_ref = D * qd, beta_ref = tau - tf + C.transpose() * qd - G;
      max_p = std::max(max_p, (P - P_ref).cwiseAbs().maxCoeff() / (1 + P_ref.norm()));
      max_b = std::max(max_b, (beta - beta_ref).cwiseAbs().maxCoeff() / (1 + beta_ref.norm()));
    }
    EXPECT_LT(max_p, 1e-12) << n << " DOF";
    EXPECT_LT(max_b, 1e-12) << n << " DOF";
  }
}

TEST(MomentumObserverInterface, RejectsBadParameters) {
  const RigidBodyModel model = two_link_arm();
  auto expect_error = [&](MomentumObserverParameters p, const std::string& needle) {
    try {
      MomentumObserver obs(model, p);
      ADD_FAILURE() << "no error for " << needle;
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
    }
  };
  MomentumObserverParameters p = default_momentum_observer_parameters(Kind::FirstOrder);
  p.gain_k = VectorXd::Constant(3, 50.0);
  expect_error(p, "gain_k has 3 entries");
  p.gain_k = (VectorXd(2) << 50.0, 0.0).finished();
  expect_error(p, "gain_k[1]");
  p = default_momentum_observer_parameters(Kind::SecondOrder);
  p.k1 = VectorXd();
  expect_error(p, "k1 has 0 entries");
  p = default_momentum_observer_parameters(Kind::SecondOrder);
  p.k2 = VectorXd::Constant(1, -0.1);
  expect_error(p, "k2[0]");
  p = default_momentum_observer_parameters(Kind::Improved);
  p.k2_min = VectorXd::Constant(1, 0.2);
  expect_error(p, "k2_min[0] = 0.2 exceeds k2_max[0]");
  p = default_momentum_observer_parameters(Kind::Improved);
  p.damping_threshold = VectorXd::Constant(1, 0.0);
  expect_error(p, "damping_threshold[0]");
  p = default_momentum_observer_parameters(Kind::Improved);
  p.gain_k = VectorXd::Constant(1, std::nan(""));
  expect_error(p, "gain_k[0]");
  MomentumObserver ok(model, default_momentum_observer_parameters(Kind::Improved));
  EXPECT_EQ(ok.parameters().k1.size(), 2);  // expanded per joint
  VectorXd z = VectorXd::Zero(2);
  ok.reset(z, z);
  EXPECT_THROW(ok.update(z, z, z, 0.0), Error);
}

// ---------------------------------------------------------------------------------------
// No allocation in the online update (nor in the continuous RHS / residual), 2 and 7 DOF;
// the 7-DOF update time is printed (the benchmark checks the 2 us target).

class MomentumObserverNoAllocation : public test::NoAllocationTest {};

TEST_F(MomentumObserverNoAllocation, UpdateDerivativeResidual) {
  test::expect_counters_work();
  for (const RigidBodyModel& model : {two_link_arm().with_friction(test_friction(2)),
                                      medarm_left_arm().with_friction(test_friction(7))}) {
    const int n = model.dof();
    VectorXd q = VectorXd::Constant(n, 0.2), qd = VectorXd::Constant(n, 0.3),
             tau = VectorXd::Constant(n, 1.0), r(n);
    for (Kind kind : {Kind::FirstOrder, Kind::SecondOrder, Kind::Improved}) {
      SCOPED_TRACE(momentum_observer_kind_name(kind));
      MomentumObserver obs(model, default_momentum_observer_parameters(kind));
      std::vector<double> x(obs.state_size()), xdot(obs.state_size());
      obs.initial_state(q, qd, x.data());
      obs.reset(q, qd, tau);
      test::expect_no_allocation("update", [&](int i) {
        q[0] = 0.2 + 1e-3 * i;
        tau[n - 1] = 1.0 + 5.0 * ((i / 50) % 2);  // switches the variable damping's K2
        obs.update(q, qd, tau, 1e-3);
      });
      test::expect_no_allocation("derivative", [&](int i) {
        q[0] = 0.2 + 1e-3 * i;
        obs.derivative(q, qd, tau, x.data(), xdot.data());
      });
      test::expect_no_allocation("residual", [&](int i) {
        q[0] = 0.2 + 1e-3 * i;
        obs.residual(q, qd, x.data(), r);
      });
    }
  }
}

}  // namespace
}  // namespace trajcal
