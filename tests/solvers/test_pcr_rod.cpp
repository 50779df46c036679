// Kirchhoff rod model of the PCR (solvers/pcr_rod.cpp): the unloaded solution is the CC model,
// equilibrium residuals recomputed by an independent RK4 in this file, convergence in the
// integrator tolerances and steps, mirror symmetry, sensitivities vs finite differences, the
// inverse, friction, warm starts, bad input, and no allocation per solve.
#include "solvers/pcr_rod.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <string>
#include <type_traits>
#include <vector>

#include "problems/error.hpp"
#include "problems/pcr_model.hpp"
#include "problems/robot.hpp"
#include "tests/support/allocation_counter.hpp"

namespace trajcal::test {
namespace {

using Integrator = PcrRodOptions::Integrator;

static_assert(!std::is_copy_constructible_v<PcrRodModel>);
static_assert(!std::is_copy_assignable_v<PcrRodModel>);

PcrModel preset(const std::string& name) {
  return PcrModel(load_pcr(name));
}

PcrArmVector angles(double a, double b) {
  PcrArmVector q(2);
  q << a, b;
  return q;
}

PcrRodOptions with_integrator(Integrator integrator) {
  PcrRodOptions o;
  o.integrator = integrator;
  return o;
}

// Motor angles within +-fraction of the limit whose CC forward kinematics exists and whose EE
// stays clear of the base line (where the chord circles become tangent).
PcrArmVector random_angles(const PcrModel& model, std::mt19937_64& rng, double fraction) {
  std::uniform_real_distribution<double> u(-fraction, fraction);
  const Eigen::Vector2d a = model.base(0), b = model.base(1);
  const Eigen::Vector2d dir = (b - a).normalized();
  for (;;) {
    PcrArmVector q(model.num_arms());
    for (int i = 0; i < q.size(); ++i) q[i] = u(rng) * model.max_motor_angle();
    Eigen::Vector2d ee;
    if (model.forward_from_motor(q, &ee) != PcrFkStatus::Ok) continue;
    const Eigen::Vector2d r = ee - a;
    const double height = dir.x() * r.y() - dir.y() * r.x();
    if (height > 0.08) return q;
  }
}

// Independent check of an equilibrium: the dimensional rod ODE integrated with RK4 from the
// returned base angle, tendon moment and tip force (m(0) = tau: the base pin carries no
// moment).
struct Tip {
  Eigen::Vector2d p;
  double theta, m;
};

Tip integrate_arm(const PcrModel& model, int arm, const PcrRodArmState& a, int steps) {
  const double ei = model.bending_stiffness();
  const double fx = a.tip_force.x(), fy = a.tip_force.y();
  auto rhs = [&](const double* y, double* d) {
    d[0] = std::cos(y[2]);
    d[1] = std::sin(y[2]);
    d[2] = y[3] / ei;
    d[3] = fx * std::sin(y[2]) - fy * std::cos(y[2]);
  };
  double y[4] = {model.base(arm).x(), model.base(arm).y(), a.base_angle, a.tendon_moment};
  const double h = model.arm_length() / steps;
  for (int k = 0; k < steps; ++k) {
    double k1[4], k2[4], k3[4], k4[4], t[4];
    rhs(y, k1);
    for (int j = 0; j < 4; ++j) t[j] = y[j] + 0.5 * h * k1[j];
    rhs(t, k2);
    for (int j = 0; j < 4; ++j) t[j] = y[j] + 0.5 * h * k2[j];
    rhs(t, k3);
    for (int j = 0; j < 4; ++j) t[j] = y[j] + h * k3[j];
    rhs(t, k4);
    for (int j = 0; j < 4; ++j) y[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
  }
  return {Eigen::Vector2d(y[0], y[1]), y[2], y[3]};
}

struct Residuals {
  double position = 0;  // max |tip - EE| [m]
  double turning = 0;   // max |theta(l) - theta(0) - r_m q / (G l_t)| [rad]
  double moment = 0;    // max |m(l) - tau| l / EI (dimensionless)
  double force = 0;     // |sum F_i - F_ext - F_friction| [N]
};

Residuals recompute_residuals(const PcrModel& model, const PcrRodResult& r,
                              const PcrRodLoads& loads, int steps = 8000) {
  const PcrParameters& p = model.params();
  Residuals out;
  Eigen::Vector2d sum = Eigen::Vector2d::Zero();
  for (int i = 0; i < model.num_arms(); ++i) {
    const PcrRodArmState& a = r.arms[i];
    const Tip tip = integrate_arm(model, i, a, steps);
    out.position = std::max(out.position, (tip.p - r.ee).norm());
    const double turning = a.motor_angle * p.spindle_radius / (p.gear_ratio * p.tendon_offset);
    out.turning = std::max(out.turning, std::abs(tip.theta - a.base_angle - turning));
    out.moment = std::max(out.moment, std::abs(tip.m - a.tendon_moment) * model.arm_length() /
                                          model.bending_stiffness());
    sum += a.tip_force;
  }
  out.force = (sum - loads.ee_force - r.friction).norm();
  return out;
}

void expect_equilibrium(const PcrModel& model, const PcrRodResult& r, const PcrRodLoads& loads,
                        double tol, const std::string& what) {
  ASSERT_TRUE(r.success()) << what << ": " << r.message;
  EXPECT_LE(r.residual_norm, 1e-10) << what;
  const Residuals res = recompute_residuals(model, r, loads);
  EXPECT_LE(res.position, tol) << what;
  EXPECT_LE(res.turning, tol) << what;
  EXPECT_LE(res.moment, tol) << what;
  EXPECT_LE(res.force, tol) << what;
}

double max_deviation_from_cc(const PcrModel& model, const PcrRodModel& rod, const PcrRodResult& r,
                             int arm, int samples) {
  const double kappa = model.curvature(r.arms[arm].motor_angle);
  Eigen::Vector2d ee_cc;
  EXPECT_EQ(model.forward_from_motor(angles(r.arms[0].motor_angle, r.arms[1].motor_angle), &ee_cc),
            PcrFkStatus::Ok);
  const std::vector<Eigen::Vector2d> cc = model.arm_shape(arm, kappa, ee_cc, samples);
  const std::vector<Eigen::Vector2d> rod_shape = rod.arm_shape(arm, samples);
  EXPECT_EQ(rod_shape.size(), static_cast<size_t>(samples));
  double worst = 0.0;
  for (int k = 0; k < samples && k < static_cast<int>(rod_shape.size()); ++k)
    worst = std::max(worst, (cc[k] - rod_shape[k]).norm());
  return worst;
}

// 1. No load: every arm is the CC arc, the EE the CC forward kinematics, tip forces vanish.
TEST(PcrRod, UnloadedIsConstantCurvature) {
  for (const char* name : {"pcr", "pcr-lab"}) {
    for (Integrator integrator : {Integrator::Cvode, Integrator::FixedStep}) {
      const PcrModel model = preset(name);
      PcrRodModel rod(model, with_integrator(integrator));
      std::mt19937_64 rng(7);
      for (int trial = 0; trial < 25; ++trial) {
        const PcrArmVector q = random_angles(model, rng, 1.0);
        const std::string what = std::string(name) +
                                 (integrator == Integrator::Cvode ? " cvode" : " rk4") + " trial " +
                                 std::to_string(trial);
        const PcrRodResult r = rod.solve(q);
        ASSERT_TRUE(r.success()) << what << ": " << r.message;
        EXPECT_TRUE(r.message.empty());
        Eigen::Vector2d ee_cc;
        ASSERT_EQ(model.forward_from_motor(q, &ee_cc), PcrFkStatus::Ok);
        EXPECT_LE((r.ee - ee_cc).norm(), 1e-8) << what;
        for (int i = 0; i < 2; ++i) {
          const double kappa = model.curvature(q[i]);
          EXPECT_LE(r.arms[i].tip_force.norm(), 1e-7) << what;
          EXPECT_NEAR(r.arms[i].tendon_moment, model.bending_stiffness() * kappa, 1e-9) << what;
          EXPECT_NEAR(
              std::remainder(r.arms[i].base_angle - model.base_angle(i, kappa, ee_cc), 2.0 * M_PI),
              0.0, 1e-8)
              << what;
          EXPECT_LE(std::abs(r.arms[i].base_angle), M_PI);
          EXPECT_NEAR(r.arms[i].motor_angle, q[i], 1e-12) << what;
          EXPECT_LE(max_deviation_from_cc(model, rod, r, i, 41), 1e-8) << what << " arm " << i;
        }
      }
    }
  }
}

// 2. Equilibrium residuals <= 1e-9, recomputed by the RK4 of this file, under loads.
TEST(PcrRod, EquilibriumResidualsIndependentlyRecomputed) {
  for (const char* name : {"pcr", "pcr-lab"}) {
    const PcrModel model = preset(name);
    PcrRodModel rod(model);
    std::mt19937_64 rng(11);
    std::uniform_real_distribution<double> force(-0.15, 0.15);
    for (int trial = 0; trial < 15; ++trial) {
      const PcrArmVector q = random_angles(model, rng, 0.5);
      PcrRodLoads loads;
      loads.ee_force = Eigen::Vector2d(force(rng), force(rng));
      if (trial % 3 == 0) {
        loads.friction_force = 0.05;
        loads.ee_velocity = Eigen::Vector2d(force(rng), force(rng));
      }
      const PcrRodResult r = rod.solve(q, loads);
      expect_equilibrium(model, r, loads, 1e-9,
                         std::string(name) + " trial " + std::to_string(trial));
      // Two-force members: each tip force lies along its arm's chord.
      for (int i = 0; i < 2; ++i) {
        const Eigen::Vector2d chord = (r.ee - model.base(i)).normalized();
        const Eigen::Vector2d f = r.arms[i].tip_force;
        EXPECT_LE(std::abs(chord.x() * f.y() - chord.y() * f.x()), 1e-9);
      }
    }
  }
}

TEST(PcrRod, LoadedArmsDeviateFromConstantCurvature) {
  const PcrModel model = preset("pcr");
  for (Integrator integrator : {Integrator::Cvode, Integrator::FixedStep}) {
    PcrRodModel rod(model, with_integrator(integrator));
    PcrRodLoads loads;
    loads.ee_force = Eigen::Vector2d(0.2, -0.1);
    const PcrRodResult r = rod.solve(angles(60.0, -80.0), loads);
    ASSERT_TRUE(r.success()) << r.message;
    Eigen::Vector2d ee_cc;
    ASSERT_EQ(model.forward_from_motor(angles(60.0, -80.0), &ee_cc), PcrFkStatus::Ok);
    EXPECT_GT((r.ee - ee_cc).norm(), 1e-3);
    EXPECT_GT(max_deviation_from_cc(model, rod, r, 0, 41), 1e-3);
    // The shape is sampled from the solve's own integration: it ends exactly at the EE.
    const std::vector<Eigen::Vector2d> shape = rod.arm_shape(0, 101);
    ASSERT_EQ(shape.size(), 101u);
    EXPECT_LE((shape.front() - model.base(0)).norm(), 1e-15);
    EXPECT_LE((shape.back() - r.ee).norm(), 1e-12);
    // Samples equally spaced in arc length: chords of 1/100 of the arm, a little shorter.
    for (size_t k = 1; k < shape.size(); ++k) {
      const double chord = (shape[k] - shape[k - 1]).norm();
      EXPECT_LE(chord, model.arm_length() / 100 + 1e-12);
      EXPECT_GT(chord, model.arm_length() / 100 * 0.999);
    }
    // The curvature along the arm is no longer constant: the turning per sample varies.
    double min_turn = 1e9, max_turn = -1e9;
    for (size_t k = 1; k + 1 < shape.size(); ++k) {
      const Eigen::Vector2d a = shape[k] - shape[k - 1], b = shape[k + 1] - shape[k];
      const double turn = std::atan2(a.x() * b.y() - a.y() * b.x(), a.dot(b));
      min_turn = std::min(min_turn, turn);
      max_turn = std::max(max_turn, turn);
    }
    EXPECT_GT(max_turn - min_turn, 1e-3);
  }
}

// 3. Results converge as the CVODE tolerances tighten, and as the RK4 steps increase.
TEST(PcrRod, ConvergesAsTolerancesTighten) {
  const PcrModel model = preset("pcr");
  PcrRodLoads loads;
  loads.ee_force = Eigen::Vector2d(-0.1, 0.12);
  const PcrArmVector q = angles(120.0, -40.0);
  std::vector<Eigen::Vector2d> ee;
  for (double tol : {1e-6, 1e-8, 1e-10, 1e-12}) {
    PcrRodOptions o;
    o.rel_tol = tol;
    o.abs_tol = tol * 1e-2;
    PcrRodModel rod(model, o);
    const PcrRodResult r = rod.solve(q, loads);
    ASSERT_TRUE(r.success()) << "rel_tol " << tol << ": " << r.message;
    ee.push_back(r.ee);
  }
  std::vector<double> diff;
  for (size_t k = 1; k < ee.size(); ++k) diff.push_back((ee[k] - ee[k - 1]).norm());
  for (size_t k = 1; k < diff.size(); ++k) EXPECT_LT(diff[k], diff[k - 1]) << k;
  EXPECT_LT(diff.back(), 1e-9);

  std::vector<Eigen::Vector2d> fixed;
  for (int steps : {25, 50, 100, 200, 400}) {
    PcrRodOptions o = with_integrator(Integrator::FixedStep);
    o.fixed_steps = steps;
    PcrRodModel rod(model, o);
    const PcrRodResult r = rod.solve(q, loads);
    ASSERT_TRUE(r.success()) << steps << " steps: " << r.message;
    fixed.push_back(r.ee);
  }
  for (size_t k = 1; k < fixed.size(); ++k) {
    const double err_prev = (fixed[k - 1] - ee.back()).norm();
    const double err = (fixed[k] - ee.back()).norm();
    EXPECT_LT(err, err_prev / 8.0) << k;  // fourth order: about 16x per halving
  }
  EXPECT_LT((fixed.back() - ee.back()).norm(), 1e-9);
}

// 4. Mirror symmetry of the symmetric preset: (a, b) -> (-b, -a), load mirrored.
TEST(PcrRod, MirrorSymmetry) {
  const PcrModel model = preset("pcr");
  const double c = 0.5 * (model.base(0).x() + model.base(1).x());
  ASSERT_NEAR(model.base(0).y(), model.base(1).y(), 1e-15);
  PcrRodModel rod(model);
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> force(-0.12, 0.12);
  for (int trial = 0; trial < 8; ++trial) {
    const PcrArmVector q = random_angles(model, rng, 0.5);
    PcrRodLoads loads, mirrored;
    loads.ee_force = Eigen::Vector2d(force(rng), force(rng));
    mirrored.ee_force = Eigen::Vector2d(-loads.ee_force.x(), loads.ee_force.y());
    rod.reset();
    const PcrRodResult a = rod.solve(q, loads);
    rod.reset();
    const PcrRodResult b = rod.solve(angles(-q[1], -q[0]), mirrored);
    ASSERT_TRUE(a.success() && b.success()) << a.message << b.message;
    EXPECT_NEAR(b.ee.x(), 2.0 * c - a.ee.x(), 1e-9);
    EXPECT_NEAR(b.ee.y(), a.ee.y(), 1e-9);
    for (int i = 0; i < 2; ++i) {
      const PcrRodArmState& s = a.arms[1 - i];
      const PcrRodArmState& t = b.arms[i];
      EXPECT_NEAR(t.tip_force.x(), -s.tip_force.x(), 1e-9);
      EXPECT_NEAR(t.tip_force.y(), s.tip_force.y(), 1e-9);
      EXPECT_NEAR(t.tendon_moment, -s.tendon_moment, 1e-9);
      EXPECT_NEAR(std::remainder(t.base_angle - (M_PI - s.base_angle), 2.0 * M_PI), 0.0, 1e-9);
    }
  }
}

// 5. Sensitivities vs finite differences of solve(); the inverse round trip.
TEST(PcrRod, SensitivitiesMatchFiniteDifferences) {
  const PcrModel model = preset("pcr");
  for (Integrator integrator : {Integrator::Cvode, Integrator::FixedStep}) {
    PcrRodModel rod(model, with_integrator(integrator));
    PcrRodLoads loads;
    loads.ee_force = Eigen::Vector2d(0.08, -0.05);
    const PcrArmVector q = angles(-70.0, 150.0);
    ASSERT_TRUE(rod.solve(q, loads).success());
    PcrEeJacobian J;
    ASSERT_TRUE(rod.ee_jacobian(&J));
    Eigen::Matrix2d C;
    ASSERT_TRUE(rod.ee_compliance(&C));
    ASSERT_EQ(J.cols(), 2);

    PcrRodModel probe(model, with_integrator(integrator));
    const double h = 1e-3;
    for (int i = 0; i < 2; ++i) {
      PcrArmVector qp = q, qm = q;
      qp[i] += h;
      qm[i] -= h;
      const PcrRodResult rp = probe.solve(qp, loads), rm = probe.solve(qm, loads);
      ASSERT_TRUE(rp.success() && rm.success());
      const Eigen::Vector2d fd = (rp.ee - rm.ee) / (2 * h);
      EXPECT_LE((fd - J.col(i)).norm(), 1e-6 * J.col(i).norm() + 1e-10) << i;
    }
    const double hf = 1e-4;
    for (int k = 0; k < 2; ++k) {
      PcrRodLoads lp = loads, lm = loads;
      lp.ee_force[k] += hf;
      lm.ee_force[k] -= hf;
      const PcrRodResult rp = probe.solve(q, lp), rm = probe.solve(q, lm);
      ASSERT_TRUE(rp.success() && rm.success());
      const Eigen::Vector2d fd = (rp.ee - rm.ee) / (2 * hf);
      EXPECT_LE((fd - C.col(k)).norm(), 1e-6 * C.col(k).norm() + 1e-10) << k;
    }
  }
}

TEST(PcrRod, UnloadedJacobianIsTheCcJacobian) {
  const PcrModel model = preset("pcr-lab");
  PcrRodModel rod(model);
  const PcrArmVector q = angles(90.0, -30.0);
  ASSERT_TRUE(rod.solve(q).success());
  PcrEeJacobian J, Jcc;
  ASSERT_TRUE(rod.ee_jacobian(&J));
  PcrArmVector kappa(2);
  for (int i = 0; i < 2; ++i) kappa[i] = model.curvature(q[i]);
  ASSERT_TRUE(model.ee_jacobian(kappa, &Jcc));
  const double dkappa_dq = 1.0 / model.params().motor_angle_per_curvature();
  EXPECT_LE((J - Jcc * dkappa_dq).norm(), 1e-8 * J.norm());
}

TEST(PcrRod, InverseRoundTrip) {
  const PcrModel model = preset("pcr");
  for (Integrator integrator : {Integrator::Cvode, Integrator::FixedStep}) {
    PcrRodModel rod(model, with_integrator(integrator));
    PcrRodLoads loads;
    loads.ee_force = Eigen::Vector2d(-0.06, 0.04);
    loads.friction_force = 0.03;
    loads.ee_velocity = Eigen::Vector2d(0.0, 0.05);
    for (const Eigen::Vector2d& target :
         {Eigen::Vector2d(0.25, 0.25), Eigen::Vector2d(0.10, 0.05), Eigen::Vector2d(0.40, 0.35),
          Eigen::Vector2d(0.30, 0.10)}) {
      PcrArmVector q;
      const PcrRodResult inv = rod.solve_inverse(target, loads, &q);
      ASSERT_TRUE(inv.success()) << inv.message;
      ASSERT_EQ(q.size(), 2);
      EXPECT_LE((inv.ee - target).norm(), 1e-15);
      PcrRodModel fresh(model, with_integrator(integrator));
      const PcrRodResult fwd = fresh.solve(q, loads);
      ASSERT_TRUE(fwd.success()) << fwd.message;
      EXPECT_LE((fwd.ee - target).norm(), 1e-9);
      // Unloaded, the inverse is the CC inverse.
      PcrArmVector q0;
      ASSERT_TRUE(rod.solve_inverse(target, {}, &q0).success());
      for (int i = 0; i < 2; ++i)
        EXPECT_NEAR(std::abs(model.curvature(q0[i])),
                    model.curvature_for_distance((target - model.base(i)).norm()), 1e-8);
    }
  }
}

TEST(PcrRod, InverseRejectsUnreachableTargets) {
  const PcrModel model = preset("pcr");
  PcrRodModel rod(model);
  PcrArmVector q;
  const PcrRodResult far = rod.solve_inverse(Eigen::Vector2d(0.25, 5.0), {}, &q);
  EXPECT_EQ(far.status, PcrRodStatus::InvalidInput);
  EXPECT_FALSE(far.message.empty());
  const PcrRodResult nan = rod.solve_inverse(Eigen::Vector2d(NAN, 0.2), {}, &q);
  EXPECT_EQ(nan.status, PcrRodStatus::InvalidInput);
  EXPECT_FALSE(rod.has_solution());
}

// 6. Friction opposes the given velocity; the force balance includes it.
TEST(PcrRod, FrictionOpposesVelocity) {
  const PcrModel model = preset("pcr");
  PcrRodModel rod(model);
  const PcrArmVector q = angles(50.0, 70.0);
  const PcrRodResult free = rod.solve(q);
  ASSERT_TRUE(free.success());
  for (const Eigen::Vector2d& v :
       {Eigen::Vector2d(0.1, 0.0), Eigen::Vector2d(-0.05, 0.05), Eigen::Vector2d(0.0, -0.2)}) {
    PcrRodLoads loads;
    loads.friction_force = 0.05;
    loads.ee_velocity = v;
    const PcrRodResult r = rod.solve(q, loads);
    ASSERT_TRUE(r.success()) << r.message;
    const Eigen::Vector2d expected = -0.05 * v / std::sqrt(v.squaredNorm() + 1e-6);
    EXPECT_LE((r.friction - expected).norm(), 1e-15);
    const Eigen::Vector2d shift = r.ee - free.ee;
    EXPECT_LT(shift.dot(v.normalized()), -1e-4) << v.transpose();
    expect_equilibrium(model, r, loads, 1e-9, "friction");
    Eigen::Vector2d sum = Eigen::Vector2d::Zero();
    for (int i = 0; i < 2; ++i) sum += r.arms[i].tip_force;
    EXPECT_LE((sum - r.friction).norm(), 1e-9);
  }
  // At rest the regularised friction vanishes.
  PcrRodLoads rest;
  rest.friction_force = 0.05;
  const PcrRodResult r = rod.solve(q, rest);
  ASSERT_TRUE(r.success());
  EXPECT_LE((r.ee - free.ee).norm(), 1e-9);
}

PcrRodOptions fixed_step_options() {
  PcrRodOptions o;
  o.integrator = PcrRodOptions::Integrator::FixedStep;
  o.fixed_steps = 100;
  return o;
}

// Implicit (backward-Euler) friction: the friction's velocity is this solve's own EE motion.
TEST(PcrRod, ImplicitFrictionIsConsistentWithTheStepItProduces) {
  const PcrModel model = preset("pcr");
  PcrRodModel rod(model, fixed_step_options());
  const double dt = 1e-3, mu_n = 0.05, eps = rod.options().friction_eps;
  PcrArmVector q = angles(50.0, 70.0);
  PcrRodResult previous = rod.solve(q);
  ASSERT_TRUE(previous.success());
  int direction_flips = 0;
  Eigen::Vector2d last_step = Eigen::Vector2d::Zero();
  for (int k = 1; k <= 300; ++k) {
    q = angles(50.0 + 0.05 * k, 70.0 - 0.03 * k);  // a steady motion, 1 ms per step
    PcrRodLoads loads;
    loads.friction_force = mu_n;
    loads.dt = dt;
    loads.previous_ee = previous.ee;
    const PcrRodResult r = rod.solve(q, loads);
    ASSERT_TRUE(r.success()) << k << ": " << r.message;
    const Eigen::Vector2d v = (r.ee - previous.ee) / dt;
    const Eigen::Vector2d expected = -mu_n * v / std::sqrt(v.squaredNorm() + eps * eps);
    EXPECT_LE((r.friction - expected).norm(), 1e-9) << k;
    Eigen::Vector2d sum = Eigen::Vector2d::Zero();
    for (int i = 0; i < 2; ++i) sum += r.arms[i].tip_force;
    EXPECT_LE((sum - r.friction).norm(), 1e-8) << k;
    if (k > 1 && last_step.dot(r.ee - previous.ee) < 0) ++direction_flips;
    last_step = r.ee - previous.ee;
    previous = r;
  }
  // A steady motion under quasi-static friction moves steadily: no chatter.
  EXPECT_EQ(direction_flips, 0);
  // The friction lags the EE behind the frictionless equilibrium, against the motion.
  PcrRodModel free_rod(model, fixed_step_options());
  const PcrRodResult free = free_rod.solve(q);
  ASSERT_TRUE(free.success());
  EXPECT_LT((previous.ee - free.ee).dot(last_step.normalized()), 0.0);
  PcrRodLoads bad;
  bad.dt = -1.0;
  EXPECT_EQ(rod.solve(q, bad).status, PcrRodStatus::InvalidInput);
}

// 7. Warm starts along a motion: few Newton iterations, the same answer as a cold solve.
TEST(PcrRod, WarmStartMatchesColdSolve) {
  const PcrModel model = preset("pcr");
  for (Integrator integrator : {Integrator::Cvode, Integrator::FixedStep}) {
    PcrRodModel warm(model, with_integrator(integrator));
    PcrRodModel cold(model, with_integrator(integrator));
    PcrRodLoads loads;
    loads.ee_force = Eigen::Vector2d(0.05, -0.08);
    loads.friction_force = 0.02;
    // 1 kHz samples of a motion at up to ~60 rad/s at the motor shaft.
    for (int k = 0; k < 200; ++k) {
      const double t = k * 1e-3;
      const PcrArmVector q = angles(40.0 + 60.0 * std::sin(3.0 * t), -20.0 + 45.0 * t);
      loads.ee_velocity = Eigen::Vector2d(std::cos(3.0 * t), 0.5) * 0.05;
      const PcrRodResult w = warm.solve(q, loads);
      ASSERT_TRUE(w.success()) << k << ": " << w.message;
      if (k > 0) {
        EXPECT_LE(w.newton_iterations, 3) << k;
      }
      if (k % 40 == 0) {
        cold.reset();
        const PcrRodResult c = cold.solve(q, loads);
        ASSERT_TRUE(c.success()) << c.message;
        EXPECT_LE((w.ee - c.ee).norm(), 1e-9) << k;
        for (int i = 0; i < 2; ++i) {
          EXPECT_LE((w.arms[i].tip_force - c.arms[i].tip_force).norm(), 1e-9) << k;
          EXPECT_NEAR(w.arms[i].tendon_moment, c.arms[i].tendon_moment, 1e-9) << k;
        }
      }
    }
  }
}

// A load far beyond EI / l^2 from a cold start: Newton from the CC guess fails, the load
// continuation finds the same equilibrium as warm solves stepping the load up.
TEST(PcrRod, LargeLoadFromColdUsesContinuation) {
  const PcrModel model = preset("pcr");
  const PcrArmVector q = angles(100.0, -100.0);
  PcrRodLoads loads;
  loads.ee_force = Eigen::Vector2d(2.0, 0.0);
  // The error of the integration grows with the load (f = F l^2 / EI = 31 here): tighter
  // tolerances keep the recomputed residuals below 1e-9.
  PcrRodOptions tight;
  tight.rel_tol = 1e-12;
  tight.abs_tol = 1e-14;
  PcrRodModel cold(model, tight);
  const PcrRodResult r = cold.solve(q, loads);
  ASSERT_TRUE(r.success()) << r.message;
  EXPECT_GT(r.newton_iterations, 30);  // more than one Newton run
  expect_equilibrium(model, r, loads, 1e-9, "large load");

  PcrRodModel stepped(model, tight);
  PcrRodResult s;
  for (int k = 0; k <= 20; ++k) {
    PcrRodLoads partial;
    partial.ee_force = loads.ee_force * (k / 20.0);
    s = stepped.solve(q, partial);
    ASSERT_TRUE(s.success()) << k << ": " << s.message;
    EXPECT_LE(s.newton_iterations, 4) << k;
  }
  EXPECT_LE((s.ee - r.ee).norm(), 1e-9);
  EXPECT_GT((r.ee - cold.cc_model().home()).norm(), 0.05);
}

// 8. Bad input comes back as InvalidInput with a message; the model stays usable.
TEST(PcrRod, BadInput) {
  const PcrModel model = preset("pcr");
  PcrRodModel rod(model);
  auto expect_invalid = [&](const PcrRodResult& r, const char* what) {
    EXPECT_EQ(r.status, PcrRodStatus::InvalidInput) << what;
    EXPECT_FALSE(r.success()) << what;
    EXPECT_FALSE(r.message.empty()) << what;
  };
  expect_invalid(rod.solve(angles(NAN, 0.0)), "NaN");
  expect_invalid(rod.solve(angles(0.0, INFINITY)), "inf");
  expect_invalid(rod.solve(angles(model.max_motor_angle() * 1.01, 0.0)), "beyond max");
  expect_invalid(rod.solve(angles(0.0, -model.max_motor_angle() - 1.0)), "beyond -max");
  PcrArmVector three(3);
  three.setZero();
  expect_invalid(rod.solve(three), "size");
  PcrRodLoads loads;
  loads.ee_force = Eigen::Vector2d(NAN, 0.0);
  expect_invalid(rod.solve(angles(0.0, 0.0), loads), "NaN force");
  loads = {};
  loads.friction_force = -1.0;
  expect_invalid(rod.solve(angles(0.0, 0.0), loads), "negative friction");
  // The chord circles do not meet: no CC guess, and no warm start yet.
  Eigen::Vector2d unused;
  ASSERT_EQ(model.forward_from_motor(angles(-350.0, 100.0), &unused), PcrFkStatus::NoIntersection);
  expect_invalid(rod.solve(angles(-350.0, 100.0)), "no intersection");
  EXPECT_FALSE(rod.has_solution());
  EXPECT_TRUE(rod.arm_shape(0, 10).empty());
  PcrEeJacobian J;
  EXPECT_FALSE(rod.ee_jacobian(&J));

  const PcrRodResult ok = rod.solve(angles(10.0, -10.0));
  EXPECT_TRUE(ok.success()) << ok.message;
  EXPECT_TRUE(rod.arm_shape(2, 10).empty());
  EXPECT_TRUE(rod.arm_shape(0, 1).empty());

  PcrRodOptions bad;
  bad.rel_tol = 0.0;
  EXPECT_THROW(PcrRodModel(model, bad), Error);
  bad = {};
  bad.fixed_steps = 0;
  EXPECT_THROW(PcrRodModel(model, bad), Error);
  bad = {};
  bad.friction_eps = -1.0;
  EXPECT_THROW(PcrRodModel(model, bad), Error);
}

TEST(PcrRod, MoveKeepsTheSolution) {
  const PcrModel model = preset("pcr");
  PcrRodModel a(model);
  const PcrRodResult r = a.solve(angles(30.0, 20.0));
  ASSERT_TRUE(r.success());
  PcrRodModel b(std::move(a));
  ASSERT_TRUE(b.has_solution());
  const PcrRodResult r2 = b.solve(angles(30.5, 20.0));
  ASSERT_TRUE(r2.success()) << r2.message;
}

class PcrRodNoAllocation : public NoAllocationTest {};

TEST_F(PcrRodNoAllocation, SolveAllocatesNothing) {
  const PcrModel model = preset("pcr");
  for (Integrator integrator : {Integrator::Cvode, Integrator::FixedStep}) {
    PcrRodModel rod(model, with_integrator(integrator));
    PcrRodLoads loads;
    loads.ee_force = Eigen::Vector2d(0.03, -0.02);
    loads.friction_force = 0.01;
    loads.ee_velocity = Eigen::Vector2d(0.02, 0.0);
    PcrArmVector q = angles(20.0, -30.0);
    bool all_ok = true;
    expect_no_allocation(
        "PcrRodModel::solve",
        [&](int i) {
          q[0] = 20.0 + 0.01 * i;
          const PcrRodResult r = rod.solve(q, loads);
          all_ok = all_ok && r.success();
        },
        200);
    EXPECT_TRUE(all_ok);
    PcrEeJacobian J;
    expect_no_allocation(
        "PcrRodModel::ee_jacobian", [&](int) { rod.ee_jacobian(&J); }, 100);
  }
}

}  // namespace
}  // namespace trajcal::test
