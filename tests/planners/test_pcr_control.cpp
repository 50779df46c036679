// PCR controllers (planners/pcr_control.cpp): the differential CC controller (Eqs. 4-7) and the
// prismatic PID (Eqs. 8-9) in closed loop on the CC kinematics, Eq. 4 itself, Eq. 8 by hand,
// the gain conversions, the motor loop (Table 2) on PcrMotorPlant, the robot commander's
// transitions (Table 3) and termination causes (Table 5), and allocation-free updates.
#include <gtest/gtest.h>

#include <cmath>
#include <set>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "planners/pcr_control.hpp"
#include "problems/error.hpp"
#include "problems/pcr_model.hpp"
#include "problems/pcr_motor.hpp"
#include "problems/robot.hpp"
#include "tests/support/allocation_counter.hpp"

namespace trajcal {
namespace {

constexpr double kKrpm = 104.7197551196598;  // (rad/s) per krpm
constexpr double kDt = 1e-3;

const PcrModel& pcr() {
  static const PcrModel model(load_pcr("pcr"));
  return model;
}

// The kinematic loop of the brief: motor angles integrate q_dot, kappa = q / (G l l_t / r_m),
// O_ee = forward(kappa).
struct LoopState {
  PcrArmVector q, kappa;
  Eigen::Vector2d ee;
  bool finite = true;
  bool fk_ok = true;
};

LoopState start_loop(const PcrModel& model, const PcrArmVector& q0) {
  LoopState s;
  s.q = q0;
  s.kappa = PcrArmVector::Zero(model.num_arms());
  for (int i = 0; i < model.num_arms(); ++i) s.kappa[i] = model.curvature(q0[i]);
  s.fk_ok = model.forward(s.kappa, &s.ee) == PcrFkStatus::Ok;
  return s;
}

template <class Controller>
void run_loop(const PcrModel& model, Controller& controller, const Eigen::Vector2d& goal,
              double seconds, LoopState& s, bool* saw_singular = nullptr) {
  const int steps = static_cast<int>(std::lround(seconds / kDt));
  for (int k = 0; k < steps && s.fk_ok && s.finite; ++k) {
    const auto& r = controller.update(s.ee, goal, s.kappa, kDt);
    if constexpr (std::is_same_v<Controller, DifferentialCcController>) {
      if (saw_singular && r.singular_damped) *saw_singular = true;
    }
    s.finite = r.q_dot.allFinite();
    s.q += r.q_dot * kDt;
    for (int i = 0; i < model.num_arms(); ++i) s.kappa[i] = model.curvature(s.q[i]);
    s.fk_ok = model.forward(s.kappa, &s.ee) == PcrFkStatus::Ok;
    s.finite = s.finite && s.ee.allFinite();
  }
}

const std::vector<Eigen::Vector2d>& goals() {
  // Test-trajectory workspace corners and centre, the repetition target, and a point 1.2 cm
  // below home (almost straight arms: the singular region again).
  static const std::vector<Eigen::Vector2d> g = {{0.25, 0.25}, {0.10, 0.10}, {0.40, 0.35},
                                                 {0.44, 0.05}, {0.05, 0.40}, {0.15, 0.20},
                                                 {0.25, 0.58}};
  return g;
}

// --- Differential CC --------------------------------------------------------------------------

TEST(DifferentialCc, ConvergesFromHomeThroughTheSingularity) {
  const PcrModel& model = pcr();
  for (const Eigen::Vector2d& goal : goals()) {
    SCOPED_TRACE(goal.transpose());
    ASSERT_EQ(model.reach_all(goal), PcrReach::Ok);
    DifferentialCcController cc(model);
    LoopState s = start_loop(model, PcrArmVector::Zero(2));
    ASSERT_TRUE(s.fk_ok);
    ASSERT_NEAR((s.ee - model.home()).norm(), 0.0, 1e-12);
    // At home both arms are straight: dh/dkappa = 0, the damped, bend-signed inverse moves.
    const DifferentialCcResult& first = cc.update(s.ee, goal, s.kappa, kDt);
    EXPECT_TRUE(first.singular_damped);
    EXPECT_TRUE(first.q_dot.allFinite());
    EXPECT_GT(first.q_dot.cwiseAbs().minCoeff(), 1.0);
    bool singular = false;
    run_loop(model, cc, goal, 20.0, s, &singular);
    ASSERT_TRUE(s.fk_ok);
    ASSERT_TRUE(s.finite);
    EXPECT_TRUE(singular);
    EXPECT_LT((s.ee - goal).norm(), 0.02);
    EXPECT_LT((s.ee - goal).norm(), 1e-4);  // the model is exact here: the P law converges
    // The arms bent to their default sides (outward).
    const PcrArmVector signs = model.default_bend_signs();
    for (int i = 0; i < 2; ++i) EXPECT_GT(s.kappa[i] * signs[i], 0.0);
  }
}

TEST(DifferentialCc, ConvergesGoalToGoal) {
  const PcrModel& model = pcr();
  DifferentialCcController cc(model);
  LoopState s = start_loop(model, PcrArmVector::Zero(2));
  for (const Eigen::Vector2d& goal : goals()) {
    SCOPED_TRACE(goal.transpose());
    run_loop(model, cc, goal, 15.0, s);
    ASSERT_TRUE(s.fk_ok && s.finite);
    EXPECT_LT((s.ee - goal).norm(), 0.02);
  }
}

// A kappa_dot + B O_dot = 0 with A = diag(dh_i/dkappa_i), B_i = (O_i - O_ee)^T / (l |O_ee - O_i|).
void expect_equation_4(const PcrModel& model, const DifferentialCcResult& r,
                       const PcrArmVector& kappa, const Eigen::Vector2d& ee, double tolerance) {
  const double l = model.arm_length();
  for (int i = 0; i < model.num_arms(); ++i) {
    const Eigen::Vector2d to_base = model.base(i) - ee;
    const double a = cc_dh_dkappa(l, kappa[i]);
    const double b_odot = to_base.dot(r.ee_velocity) / (l * to_base.norm());
    EXPECT_NEAR(a * r.kappa_dot[i] + b_odot, 0.0, tolerance * std::abs(b_odot)) << "arm " << i;
  }
}

TEST(DifferentialCc, SatisfiesEquation4AwayFromTheSingularity) {
  const PcrModel& model = pcr();
  PcrArmVector kappa(2);
  kappa << -2.0, 1.5;
  Eigen::Vector2d ee;
  ASSERT_EQ(model.forward(kappa, &ee), PcrFkStatus::Ok);
  const Eigen::Vector2d goal = ee + Eigen::Vector2d(0.03, -0.02);

  DifferentialCcParameters exact;
  exact.damping = 0.0;
  DifferentialCcController cc(model, exact);
  const DifferentialCcResult& r = cc.update(ee, goal, kappa, kDt);
  EXPECT_FALSE(r.singular_damped);
  EXPECT_FALSE(r.speed_limited);
  // Eq. 5 with the krpm interpretation: O_dot = 0.01 * 104.72 (O_goal - O_ee).
  EXPECT_NEAR((r.ee_velocity - 0.01 * kKrpm * (goal - ee)).norm(), 0.0, 1e-12);
  expect_equation_4(model, r, kappa, ee, 1e-12);
  // The commanded curvature rates really produce O_dot (the model's EE Jacobian) and
  // q_dot = G l l_t / r_m kappa_dot (Eq. 7).
  PcrEeJacobian J;
  ASSERT_TRUE(model.ee_jacobian(kappa, &J));
  EXPECT_NEAR((J * r.kappa_dot - r.ee_velocity).norm(), 0.0, 1e-9 * r.ee_velocity.norm());
  const double per_curvature = 64.0 * 0.80 * 0.011 / 0.011;
  for (int i = 0; i < 2; ++i) EXPECT_NEAR(r.q_dot[i], per_curvature * r.kappa_dot[i], 1e-12);

  // With the default damping the inverse is only slightly damped here.
  DifferentialCcController damped(model);
  const DifferentialCcResult& rd = damped.update(ee, goal, kappa, kDt);
  expect_equation_4(model, rd, kappa, ee, 1e-2);
}

TEST(DifferentialCc, ThreeArmsPerArmLeastSquares) {
  PcrParameters params = load_pcr("pcr");
  params.bases = {{-0.05, -0.15}, {0.25, -0.25}, {0.55, -0.15}};
  const PcrModel model(params);
  const Eigen::Vector2d ee(0.22, 0.30), goal(0.30, 0.25);
  PcrArmVector signs(3), kappa(3);
  signs << -1.0, 1.0, 1.0;
  for (int i = 0; i < 3; ++i)
    kappa[i] = signs[i] * model.curvature_for_distance((ee - model.base(i)).norm());
  ASSERT_TRUE(kappa.allFinite());
  DifferentialCcParameters p;
  p.damping = 0.0;
  p.bend_signs = signs;
  DifferentialCcController cc(model, p);
  const DifferentialCcResult& r = cc.update(ee, goal, kappa, kDt);
  ASSERT_EQ(r.kappa_dot.size(), 3);
  expect_equation_4(model, r, kappa, ee, 1e-12);
  // Each arm's chord follows the EE distance: d/dt c(kappa_i) = d/dt |O_ee - O_i|.
  for (int i = 0; i < 3; ++i) {
    const Eigen::Vector2d u = (ee - model.base(i)).normalized();
    EXPECT_NEAR(cc_chord_derivative(model.arm_length(), kappa[i]) * r.kappa_dot[i],
                u.dot(r.ee_velocity), 1e-12);
  }
}

TEST(DifferentialCc, SpeedLimitScalesAllArms) {
  const PcrModel& model = pcr();
  DifferentialCcParameters p;
  p.max_motor_speed = 10.0;
  DifferentialCcController cc(model, p);
  PcrArmVector kappa(2);
  kappa << -2.0, 1.5;
  Eigen::Vector2d ee;
  ASSERT_EQ(model.forward(kappa, &ee), PcrFkStatus::Ok);
  const DifferentialCcResult& r = cc.update(ee, Eigen::Vector2d(0.1, 0.1), kappa, kDt);
  EXPECT_TRUE(r.speed_limited);
  EXPECT_NEAR(r.q_dot.cwiseAbs().maxCoeff(), 10.0, 1e-12);
  const PcrArmVector unlimited = model.params().motor_angle_per_curvature() * r.kappa_dot;
  EXPECT_NEAR(r.q_dot[0] / r.q_dot[1], unlimited[0] / unlimited[1], 1e-12);
}

TEST(DifferentialCc, RejectsBadParameters) {
  const PcrModel& model = pcr();
  DifferentialCcParameters p;
  p.bend_signs = PcrArmVector::Ones(3);
  EXPECT_THROW(DifferentialCcController(model, p), Error);
  p = {};
  p.straight_curvature = 0.0;
  EXPECT_THROW(DifferentialCcController(model, p), Error);
  p = {};
  p.kp = -1.0;
  EXPECT_THROW(DifferentialCcController(model, p), Error);
}

// --- Prismatic PID ----------------------------------------------------------------------------

TEST(PrismaticPid, GainConversions) {
  const PcrModel& model = pcr();
  PrismaticPidController pid(model);
  EXPECT_NEAR(pid.kp_si(), 4.0 * 104.7197551, 1e-6);
  EXPECT_EQ(pid.ki_si(), 0.0);
  EXPECT_EQ(pid.kd_si(), 0.0);
  PrismaticPidParameters p;
  p.ki = 0.5;
  p.kd = 0.25;
  PrismaticPidController full(model, p);
  EXPECT_NEAR(full.ki_si(), 0.5 * kKrpm, 1e-9);
  EXPECT_NEAR(full.kd_si(), 0.25 * kKrpm, 1e-9);
  DifferentialCcController cc(model);
  EXPECT_NEAR(cc.ee_gain_si(), 0.01 * kKrpm, 1e-12);
}

TEST(PrismaticPid, Equation8ByHand) {
  const PcrModel& model = pcr();  // bases (-0.05, -0.15), (0.55, -0.15)
  // O_ee = (0.25, 0.25): 0.5 m from both bases (3-4-5). O_goal = (0.25, 0.05): sqrt(0.13) m.
  const Eigen::Vector2d ee(0.25, 0.25), goal(0.25, 0.05);
  const double k = model.curvature_for_distance(0.5);
  PcrArmVector kappa(2);
  kappa << -k, k;  // the default bend sides: arm 0 clockwise, arm 1 counter-clockwise
  PrismaticPidController pid(model);
  const PrismaticPidResult& r = pid.update(ee, goal, kappa, kDt);
  const double e = 0.3605551275463989 - 0.5;  // both arms must shorten by 13.9 cm
  EXPECT_NEAR(r.error[0], e, 1e-12);
  EXPECT_NEAR(r.error[1], e, 1e-12);
  // Shortening = more curvature on the arm's own side: q_dot_i = -s_i Kp e_i.
  EXPECT_NEAR(r.q_dot[0], 4.0 * kKrpm * e, 1e-9);   // arm 0: more negative
  EXPECT_NEAR(r.q_dot[1], -4.0 * kKrpm * e, 1e-9);  // arm 1: more positive
  EXPECT_LT(r.q_dot[0], 0.0);
  EXPECT_GT(r.q_dot[1], 0.0);
  EXPECT_FALSE(r.speed_limited);

  // Asymmetric: O_goal = (0.55, 0.35): 0.781 m from O_1 (extend arm 0), 0.5 m from O_2.
  const PrismaticPidResult& r2 = pid.update(ee, Eigen::Vector2d(0.55, 0.35), kappa, kDt);
  EXPECT_NEAR(r2.error[0], std::sqrt(0.61) - 0.5, 1e-12);
  EXPECT_NEAR(r2.error[1], 0.0, 1e-12);
  EXPECT_GT(r2.q_dot[0], 0.0);  // extending arm 0 = straightening = q_0 back towards 0
  EXPECT_NEAR(r2.q_dot[1], 0.0, 1e-9);
}

TEST(PrismaticPid, IntegralDerivativeAndAntiWindup) {
  const PcrModel& model = pcr();
  PrismaticPidParameters p;
  p.kp = 0.0;
  p.ki = 1.0;
  p.kd = 0.5;
  p.integral_limit = 0.01;
  p.max_motor_speed = 1e6;
  PrismaticPidController pid(model, p);
  const Eigen::Vector2d ee(0.25, 0.25);
  PcrArmVector kappa(2);
  kappa << -3.0, 3.0;
  const Eigen::Vector2d g1(0.25, 0.05), g2(0.25, 0.10);
  const PrismaticPidResult& r = pid.update(ee, g1, kappa, kDt);
  const double e1 = r.error[0];
  EXPECT_EQ(r.error_rate[0], 0.0);  // no derivative on the first update
  EXPECT_NEAR(r.integral[0], e1 * kDt, 1e-15);
  pid.update(ee, g2, kappa, kDt);
  const double e2 = r.error[0];
  EXPECT_NEAR(r.error_rate[0], (e2 - e1) / kDt, 1e-9);
  EXPECT_NEAR(r.integral[0], (e1 + e2) * kDt, 1e-15);
  EXPECT_NEAR(r.q_dot[0], 1.0 * (0.5 * kKrpm * r.error_rate[0] + kKrpm * r.integral[0]), 1e-9);
  for (int k = 0; k < 10000; ++k) pid.update(ee, g2, kappa, kDt);
  EXPECT_NEAR(r.integral[0], -0.01, 1e-15);  // clamped at the limit
  pid.reset();
  EXPECT_EQ(r.integral[0], 0.0);
  pid.update(ee, g2, kappa, kDt);
  EXPECT_EQ(r.error_rate[0], 0.0);

  // While speed-limited the integral does not grow.
  p.max_motor_speed = 1e-3;
  PrismaticPidController limited(model, p);
  for (int k = 0; k < 100; ++k) limited.update(ee, g2, kappa, kDt);
  EXPECT_TRUE(limited.result().speed_limited);
  EXPECT_EQ(limited.result().integral[0], 0.0);
}

TEST(PrismaticPid, ConvergesFromHome) {
  const PcrModel& model = pcr();
  for (const Eigen::Vector2d& goal : goals()) {
    SCOPED_TRACE(goal.transpose());
    PrismaticPidController pid(model);
    LoopState s = start_loop(model, PcrArmVector::Zero(2));
    run_loop(model, pid, goal, 25.0, s);
    ASSERT_TRUE(s.fk_ok);
    ASSERT_TRUE(s.finite);
    EXPECT_LT((s.ee - goal).norm(), 0.02);
    EXPECT_LT((s.ee - goal).norm(), 1e-3);
  }
}

TEST(PrismaticPid, ConvergesGoalToGoalAndWithTheOtherBendSides) {
  const PcrModel& model = pcr();
  PrismaticPidController pid(model);
  LoopState s = start_loop(model, PcrArmVector::Zero(2));
  for (const Eigen::Vector2d& goal : goals()) {
    SCOPED_TRACE(goal.transpose());
    run_loop(model, pid, goal, 20.0, s);
    ASSERT_TRUE(s.fk_ok && s.finite);
    EXPECT_LT((s.ee - goal).norm(), 0.02);
  }
  // Arms bent inward instead: the sign follows the arm's actual bend side.
  PrismaticPidParameters p;
  p.bend_signs = -model.default_bend_signs();
  PrismaticPidController inward(model, p);
  LoopState t = start_loop(model, PcrArmVector::Zero(2));
  run_loop(model, inward, Eigen::Vector2d(0.25, 0.25), 20.0, t);
  ASSERT_TRUE(t.fk_ok && t.finite);
  EXPECT_LT((t.ee - Eigen::Vector2d(0.25, 0.25)).norm(), 0.02);
  for (int i = 0; i < 2; ++i) EXPECT_LT(t.kappa[i] * model.default_bend_signs()[i], 0.0);
}

TEST(PrismaticPid, BendSign) {
  EXPECT_EQ(pcr_bend_sign(0.0, -1.0, 0.02), -1.0);
  EXPECT_EQ(pcr_bend_sign(0.01, -1.0, 0.02), -1.0);
  EXPECT_EQ(pcr_bend_sign(0.03, -1.0, 0.02), 1.0);
  EXPECT_EQ(pcr_bend_sign(-0.03, 1.0, 0.02), -1.0);
}

// --- Motor controller -------------------------------------------------------------------------

TEST(PcrMotorController, GainConversions) {
  PcrMotorController c;
  const double rev = 2.0 * M_PI;
  const PidGains pos = c.gains_si(PcrMotorMode::Position);
  EXPECT_NEAR(pos.kp, 20.0 / rev, 1e-12);
  EXPECT_NEAR(pos.ki, 10.0 / rev, 1e-12);
  EXPECT_NEAR(pos.kd, 0.2 / rev, 1e-12);
  const PidGains rec = c.gains_si(PcrMotorMode::Recovery);
  EXPECT_NEAR(rec.kp, 0.05 / rev, 1e-12);
  EXPECT_NEAR(rec.ki, 0.03 / rev, 1e-12);
  EXPECT_NEAR(rec.kd, 0.7 / rev, 1e-12);
  const PidGains vel = c.gains_si(PcrMotorMode::Velocity);
  EXPECT_NEAR(vel.kp, 3.0 / kKrpm, 1e-12);
  EXPECT_NEAR(vel.ki, 60.0 / kKrpm, 1e-12);
  EXPECT_EQ(vel.kd, 0.0);
}

struct MotorRun {
  double max_current = 0.0;
  double max_speed = 0.0;
};

MotorRun run_motor(PcrMotorPlant& plant, PcrMotorController& c, const PcrMotorSetpoint& sp,
                   double seconds) {
  MotorRun run;
  const int steps = static_cast<int>(std::lround(seconds / kDt));
  for (int k = 0; k < steps; ++k) {
    const double i = c.update(sp, plant.measured_position(), plant.velocity(), kDt);
    run.max_current = std::max(run.max_current, std::abs(i));
    plant.step(i, 0.0, kDt);
    run.max_speed = std::max(run.max_speed, std::abs(plant.velocity()));
  }
  return run;
}

TEST(PcrMotorController, PositionModeConvergesWithinTheCurrentLimit) {
  PcrMotorPlant plant;
  PcrMotorController c;
  const PcrMotorSetpoint sp{PcrMotorMode::Position, 2.0 * M_PI, 0.0};  // one revolution
  // No derivative kick: the first output is Kp e (clamped).
  EXPECT_EQ(c.update(sp, 0.0, 0.0, kDt), 2.5);
  c.reset();
  const MotorRun run = run_motor(plant, c, sp, 3.0);
  EXPECT_LE(run.max_current, 2.5);
  EXPECT_EQ(run.max_current, 2.5);  // the step saturates at first
  EXPECT_NEAR(plant.angle(), 2.0 * M_PI, 5e-3);
  EXPECT_NEAR(plant.velocity(), 0.0, 0.05);
  // Small steps stay linear: Kp e.
  PcrMotorController small;
  EXPECT_NEAR(small.update({PcrMotorMode::Position, 0.1, 0.0}, 0.0, 0.0, kDt),
              0.1 * 20.0 / (2.0 * M_PI) + 10.0 / (2.0 * M_PI) * 0.1 * kDt, 1e-12);
}

TEST(PcrMotorController, VelocityModeTracks) {
  PcrMotorPlant plant;
  PcrMotorController c;
  const PcrMotorSetpoint sp{PcrMotorMode::Velocity, 0.0, 100.0};
  const MotorRun run = run_motor(plant, c, sp, 1.0);
  EXPECT_LE(run.max_current, 2.5);
  EXPECT_NEAR(plant.velocity(), 100.0, 0.1);
  run_motor(plant, c, {PcrMotorMode::Velocity, 0.0, -50.0}, 1.0);
  EXPECT_NEAR(plant.velocity(), -50.0, 0.1);
  // The integral holds the friction: zero steady-state error.
  run_motor(plant, c, {PcrMotorMode::Velocity, 0.0, 20.0}, 2.0);
  EXPECT_NEAR(plant.velocity(), 20.0, 1e-3);
}

TEST(PcrMotorController, RecoveryModeReturnsToZeroSlowly) {
  const double q0 = 3.0 * 2.0 * M_PI;
  PcrMotorPlant plant(PcrMotorParameters{}, q0);
  PcrMotorController c;
  const PcrMotorSetpoint sp{PcrMotorMode::Recovery, 0.0, 0.0};
  const MotorRun first = run_motor(plant, c, sp, 1.0);
  EXPECT_GT(plant.angle(), 0.8 * q0);  // gentle: Kp 0.05 A/rev
  EXPECT_LT(plant.angle(), q0);
  const MotorRun rest = run_motor(plant, c, sp, 119.0);
  EXPECT_LT(std::abs(plant.angle()), 0.05 * q0);
  EXPECT_LT(std::max(first.max_current, rest.max_current), 0.25);
  EXPECT_LT(std::max(first.max_speed, rest.max_speed), 10.0);
  // Position mode from the same start is an order of magnitude faster.
  PcrMotorPlant fast(PcrMotorParameters{}, q0);
  PcrMotorController fc;
  run_motor(fast, fc, {PcrMotorMode::Position, 0.0, 0.0}, 1.0);
  EXPECT_LT(std::abs(fast.angle()), 0.01);
}

TEST(PcrMotorController, AntiWindupAndModeChanges) {
  PcrMotorController c;
  // A blocked motor: the position error never closes; the integral must not run away.
  for (int k = 0; k < 100000; ++k) c.update({PcrMotorMode::Position, 100.0, 0.0}, 0.0, 0.0, kDt);
  const PidGains g = c.gains_si(PcrMotorMode::Position);
  EXPECT_LE(std::abs(g.ki * c.integral()), 2.5 + 1e-12);
  EXPECT_LT(std::abs(c.integral()), 1e-9);  // saturated by P alone: never integrated
  // Released near the goal, the output is not held in saturation by a wound-up integral.
  EXPECT_NEAR(c.update({PcrMotorMode::Position, 100.0, 0.0}, 100.0, 0.0, kDt), 0.0, 1e-12);
  // Mode change resets the integrator; Off gives zero current.
  c.update({PcrMotorMode::Velocity, 0.0, 1.0}, 0.0, 0.0, kDt);
  EXPECT_NEAR(c.integral(), 1.0 * kDt, 1e-15);
  EXPECT_EQ(c.update({PcrMotorMode::Off, 0.0, 0.0}, 0.0, 0.0, kDt), 0.0);
  EXPECT_EQ(c.update({PcrMotorMode::Position, 0.0, 0.0}, 0.0, 0.0, kDt), 0.0);
  EXPECT_EQ(c.integral(), 0.0);
  // Position mode: Kd acts on the velocity error (v_ref - v), not on the reference.
  PcrMotorController d;
  EXPECT_NEAR(d.update({PcrMotorMode::Position, 0.0, 0.0}, 0.0, 10.0, kDt), -10.0 * g.kd, 1e-12);
}

// --- Commander --------------------------------------------------------------------------------

using S = PcrCommanderState;
using T = PcrTermination;
using C = PcrUserCommand;

// A scripted sequence of 1 kHz ticks; time = tick index * 1 ms.
class Script {
 public:
  explicit Script(PcrCommander& commander) : c_(commander) {
    in.tracker = PcrTrackerReading::Valid;
    in.ee = Eigen::Vector2d(0.25, 0.59);
    in.goal = Eigen::Vector2d(0.25, 0.25);
    in.motor_angles = PcrArmVector::Zero(2);
    in.joint_goal = PcrArmVector::Zero(2);
  }
  const PcrCommanderOutput& tick(C command = C::None) {
    in.time = static_cast<double>(ticks_) * kDt;
    in.command = command;
    ++ticks_;
    const PcrCommanderOutput& out = c_.tick(in);
    in.command = C::None;
    return out;
  }
  // Ticks for `seconds`; stops early (returning false) when the state changes.
  bool run_while_state(double seconds) {
    const S state = c_.state();
    const long n = std::lround(seconds / kDt);
    for (long k = 0; k < n; ++k)
      if (tick().state != state) return false;
    return true;
  }
  double time() const { return static_cast<double>(ticks_) * kDt; }

  PcrCommanderInput in;

 private:
  PcrCommander& c_;
  long ticks_ = 0;
};

TEST(PcrCommander, StartsReadyHoldingTheMotors) {
  PcrCommander c;
  Script s(c);
  s.in.motor_angles << 0.3, -0.2;
  const PcrCommanderOutput& o = s.tick();
  EXPECT_EQ(o.state, S::Ready);
  EXPECT_EQ(o.control, PcrRobotControl::Hold);
  EXPECT_EQ(o.motor_mode, PcrMotorMode::Position);
  EXPECT_EQ(o.hold_angles, s.in.motor_angles);
  EXPECT_FALSE(o.sample_active);
  EXPECT_EQ(c.last_termination(), T::None);
  EXPECT_EQ(c.transitions_total(), 0u);
  // Commands that mean nothing in READY.
  for (const C cmd : {C::Terminate, C::Release, C::Reset}) EXPECT_EQ(s.tick(cmd).state, S::Ready);
}

TEST(PcrCommander, StoppedUntilReleased) {
  PcrCommander c;
  Script s(c);
  EXPECT_EQ(s.tick(C::Stop).state, S::Stopped);
  EXPECT_EQ(c.output().control, PcrRobotControl::Hold);
  EXPECT_EQ(s.tick(C::StartRandomTracking).state, S::Stopped);  // blocked from tracking
  EXPECT_EQ(s.tick(C::Terminate).state, S::Stopped);
  EXPECT_EQ(s.tick(C::Release).state, S::Ready);
  EXPECT_EQ(c.last_termination(), T::None);
}

TEST(PcrCommander, ReferenceStartingHoldingTrackingFinished) {
  PcrCommanderParameters p;
  p.hold_period = 2.0;
  PcrCommander c(p);
  Script s(c);
  s.in.goal = Eigen::Vector2d(0.25, 0.10);  // the reference's start point
  const PcrCommanderOutput& o = s.tick(C::StartReference);
  EXPECT_EQ(o.state, S::ReferenceStarting);
  EXPECT_EQ(o.control, PcrRobotControl::TaskSpace);
  EXPECT_EQ(o.motor_mode, PcrMotorMode::Velocity);
  EXPECT_TRUE(o.sample_active);
  // Moving towards the start (fast enough not to stall); 2.01 cm away is not there yet.
  for (int k = 0; k < 1000; ++k) {
    s.in.ee.y() = 0.59 - (0.59 - 0.1201) * (k + 1) / 1000.0;
    ASSERT_EQ(s.tick().state, S::ReferenceStarting) << k;
  }
  s.in.ee.y() = 0.1199;  // 1.99 cm
  EXPECT_EQ(s.tick().state, S::Holding);
  EXPECT_EQ(c.output().control, PcrRobotControl::Hold);
  EXPECT_EQ(c.output().motor_mode, PcrMotorMode::Position);
  EXPECT_TRUE(c.output().sample_active);
  // Holding still for the hold period (no stall there), then tracking.
  EXPECT_TRUE(s.run_while_state(1.99));
  EXPECT_FALSE(s.run_while_state(0.02));
  EXPECT_EQ(c.state(), S::ReferenceTracking);
  EXPECT_EQ(c.output().control, PcrRobotControl::TaskSpace);
  for (int k = 0; k < 3000; ++k) {
    s.in.ee.x() = 0.25 + 0.01 * k * kDt;  // 1 cm/s along the reference
    ASSERT_EQ(s.tick().state, S::ReferenceTracking);
  }
  s.in.reference_finished = true;
  const PcrCommanderOutput& done = s.tick();
  EXPECT_EQ(done.state, S::Ready);
  EXPECT_TRUE(done.terminated);
  EXPECT_EQ(done.termination, T::TrackingFinished);
  EXPECT_EQ(c.last_termination(), T::TrackingFinished);
  ASSERT_EQ(c.log_size(), 4u);
  const S expected[][2] = {{S::Ready, S::ReferenceStarting},
                           {S::ReferenceStarting, S::Holding},
                           {S::Holding, S::ReferenceTracking},
                           {S::ReferenceTracking, S::Ready}};
  for (std::size_t i = 0; i < 4; ++i) {
    EXPECT_EQ(c.log(i).from, expected[i][0]) << i;
    EXPECT_EQ(c.log(i).to, expected[i][1]) << i;
  }
  EXPECT_EQ(c.log(3).cause, T::TrackingFinished);
  EXPECT_EQ(c.log(1).cause, T::None);
}

TEST(PcrCommander, RandomTrackingSuccessThenNextSample) {
  PcrCommander c;
  Script s(c);
  EXPECT_EQ(s.tick(C::StartRandomTracking).state, S::RandomTracking);
  s.in.ee = s.in.goal + Eigen::Vector2d(0.0, 0.021);
  EXPECT_FALSE(s.tick().terminated);
  s.in.ee = s.in.goal + Eigen::Vector2d(0.0, 0.019);
  const PcrCommanderOutput& o = s.tick();
  EXPECT_TRUE(o.terminated);
  EXPECT_EQ(o.termination, T::Success);
  EXPECT_EQ(o.state, S::RandomTracking);  // Table 3: left only by the user
  EXPECT_FALSE(o.sample_active);
  EXPECT_EQ(o.control, PcrRobotControl::Hold);
  EXPECT_EQ(c.last_termination(), T::Success);
  EXPECT_EQ(c.log(c.log_size() - 1).from, S::RandomTracking);
  EXPECT_EQ(c.log(c.log_size() - 1).to, S::RandomTracking);
  // Waiting for the next goal: no stall, no repeated success.
  for (int k = 0; k < 6000; ++k) ASSERT_FALSE(s.tick().terminated);
  EXPECT_EQ(c.state(), S::RandomTracking);
  // A new goal starts the next sample.
  s.in.goal = Eigen::Vector2d(0.15, 0.20);
  EXPECT_TRUE(s.tick().sample_active);
  EXPECT_EQ(c.output().control, PcrRobotControl::TaskSpace);
  const PcrCommanderOutput& t = s.tick(C::Terminate);
  EXPECT_EQ(t.state, S::Ready);
  EXPECT_EQ(t.termination, T::UserTerminated);
}

TEST(PcrCommander, StallAfterMoreThanFiveSecondsOfSlowEe) {
  PcrCommander c;
  Script s(c);
  s.tick(C::StartRandomTracking);
  // Moving at 2 mm/s for 10 s: no stall.
  for (int k = 0; k < 10000; ++k) {
    s.in.ee.y() -= 0.002 * kDt;
    ASSERT_EQ(s.tick().state, S::RandomTracking) << k;
  }
  // Then creeping at 0.5 mm/s (< 1 mm/s): stalled only after more than 5 s.
  const double slow_since = s.time() - kDt;
  for (int k = 0;; ++k) {
    s.in.ee.y() -= 0.0005 * kDt;
    const PcrCommanderOutput& o = s.tick();
    const double t = s.time() - kDt;
    if (o.state != S::RandomTracking) {
      EXPECT_GT(t - slow_since, 5.0);
      EXPECT_LT(t - slow_since, 5.0 + 3 * kDt);
      EXPECT_EQ(o.state, S::Ready);
      EXPECT_EQ(o.termination, T::Stalled);
      break;
    }
    ASSERT_LT(k, 6000) << "never stalled";
  }
  EXPECT_EQ(c.last_termination(), T::Stalled);
}

TEST(PcrCommander, TrackerLostAfterThreeConsecutiveMissingReadings) {
  PcrCommander c;
  Script s(c);
  s.tick(C::StartManualTask);
  ASSERT_EQ(c.state(), S::ManualTrackingTask);
  auto reading = [&](PcrTrackerReading r) {
    s.in.tracker = r;
    s.in.ee.y() -= 1e-5;  // moving: no stall
    return s.tick().state;
  };
  using R = PcrTrackerReading;
  // Two missing, then a valid one: not lost; nor with "no reading" ticks in between.
  for (int round = 0; round < 3; ++round) {
    EXPECT_EQ(reading(R::Missing), S::ManualTrackingTask);
    EXPECT_EQ(reading(R::None), S::ManualTrackingTask);
    EXPECT_EQ(reading(R::Missing), S::ManualTrackingTask);
    EXPECT_EQ(c.consecutive_missing(), 2);
    EXPECT_EQ(reading(R::Valid), S::ManualTrackingTask);
    EXPECT_EQ(c.consecutive_missing(), 0);
  }
  EXPECT_EQ(reading(R::Missing), S::ManualTrackingTask);
  EXPECT_EQ(reading(R::None), S::ManualTrackingTask);
  EXPECT_EQ(reading(R::Missing), S::ManualTrackingTask);
  EXPECT_EQ(reading(R::Missing), S::Recover);
  EXPECT_EQ(c.output().termination, T::TrackerLost);
  EXPECT_EQ(c.output().control, PcrRobotControl::Home);
  EXPECT_EQ(c.output().motor_mode, PcrMotorMode::Recovery);
  // Recovery runs on the encoders: no tracker needed, user commands ignored.
  s.in.motor_angles << 3.0, -2.0;
  EXPECT_EQ(s.tick(C::StartRandomTracking).state, S::Recover);
  EXPECT_EQ(s.tick(C::Terminate).state, S::Recover);
  for (int k = 0; k < 1000; ++k) {
    s.in.motor_angles *= 0.9995;
    ASSERT_EQ(s.tick().state, S::Recover);
  }
  s.in.motor_angles << 0.06, -0.01;  // not within 0.05 rad yet
  EXPECT_EQ(s.tick().state, S::Recover);
  s.in.motor_angles << 0.04, -0.01;
  const PcrCommanderOutput& o = s.tick();
  EXPECT_EQ(o.state, S::Ready);
  EXPECT_FALSE(o.terminated);  // the sample already ended with TrackerLost
  EXPECT_EQ(c.last_termination(), T::TrackerLost);
}

TEST(PcrCommander, TrackerLostWhileHoldingToo) {
  PcrCommander c;
  Script s(c);
  s.in.goal = s.in.ee;
  s.tick(C::StartReference);
  EXPECT_EQ(s.tick().state, S::Holding);
  s.in.tracker = PcrTrackerReading::Missing;
  s.tick();
  s.tick();
  EXPECT_EQ(s.tick().state, S::Recover);
  EXPECT_EQ(c.last_termination(), T::TrackerLost);
}

TEST(PcrCommander, RecoveryCommandAndFailedRecovery) {
  PcrCommanderParameters p;
  p.recovery_timeout = 3.0;
  PcrCommander c(p);
  Script s(c);
  s.tick(C::StartManualTask);
  const PcrCommanderOutput& o = s.tick(C::Recover);
  EXPECT_EQ(o.state, S::Recover);
  EXPECT_EQ(o.termination, T::Recovery);
  // The motors never get home: a failed recovery attempt is an error.
  s.in.motor_angles << 1.0, 1.0;
  EXPECT_TRUE(s.run_while_state(2.99));
  EXPECT_FALSE(s.run_while_state(0.02));
  EXPECT_EQ(c.state(), S::Error);
  EXPECT_EQ(c.last_termination(), T::Error);
  // Recover from READY: home without ending a sample.
  PcrCommander r;
  Script t(r);
  t.in.motor_angles << 1.0, 1.0;
  const PcrCommanderOutput& h = t.tick(C::Recover);
  EXPECT_EQ(h.state, S::Recover);
  EXPECT_FALSE(h.terminated);
  t.in.motor_angles.setZero();
  EXPECT_EQ(t.tick().state, S::Ready);
}

TEST(PcrCommander, ModeSwitches) {
  PcrCommander c;
  Script s(c);
  s.tick(C::StartRandomTracking);
  const PcrCommanderOutput& a = s.tick(C::StartManualTask);
  EXPECT_EQ(a.state, S::ManualTrackingTask);
  EXPECT_EQ(a.termination, T::ModeSwitch);
  EXPECT_TRUE(a.sample_active);
  const PcrCommanderOutput& b = s.tick(C::StartManualJoint);
  EXPECT_EQ(b.state, S::ManualTrackingJoint);
  EXPECT_EQ(b.termination, T::ModeSwitch);
  const PcrCommanderOutput& d = s.tick(C::StartReference);
  EXPECT_EQ(d.state, S::ReferenceStarting);
  EXPECT_EQ(d.termination, T::ModeSwitch);
  const PcrCommanderOutput& e = s.tick(C::Stop);
  EXPECT_EQ(e.state, S::Stopped);
  EXPECT_EQ(e.termination, T::ModeSwitch);
}

TEST(PcrCommander, ManualJointTrackingUsesEncodersOnly) {
  PcrCommander c;
  Script s(c);
  s.in.joint_goal << 5.0, -4.0;
  s.in.motor_angles << 0.0, 0.0;
  const PcrCommanderOutput& o = s.tick(C::StartManualJoint);
  EXPECT_EQ(o.state, S::ManualTrackingJoint);
  EXPECT_EQ(o.control, PcrRobotControl::JointPosition);
  EXPECT_EQ(o.motor_mode, PcrMotorMode::Position);
  // Tracker lost and a motionless EE do not matter in joint space.
  s.in.tracker = PcrTrackerReading::Missing;
  for (int k = 0; k < 6000; ++k) ASSERT_EQ(s.tick().state, S::ManualTrackingJoint);
  s.in.motor_angles << 4.96, -3.97;
  const PcrCommanderOutput& done = s.tick();
  EXPECT_EQ(done.termination, T::Success);
  EXPECT_EQ(done.state, S::ManualTrackingJoint);
  EXPECT_EQ(s.tick(C::Terminate).state, S::Ready);
  EXPECT_EQ(c.last_termination(), T::Success);  // no sample was active any more
}

TEST(PcrCommander, ErrorIsLeftOnlyByReset) {
  PcrCommander c;
  Script s(c);
  s.tick(C::StartRandomTracking);
  s.in.fault = true;
  const PcrCommanderOutput& o = s.tick();
  EXPECT_EQ(o.state, S::Error);
  EXPECT_EQ(o.termination, T::Error);
  EXPECT_EQ(o.control, PcrRobotControl::None);
  EXPECT_EQ(o.motor_mode, PcrMotorMode::Off);
  EXPECT_EQ(s.tick(C::Reset).state, S::Error);  // the fault is still there
  s.in.fault = false;
  for (const C cmd : {C::None, C::Release, C::Terminate, C::StartRandomTracking, C::StartReference,
                      C::Recover, C::Stop})
    EXPECT_EQ(s.tick(cmd).state, S::Error) << to_string(cmd);
  s.in.motor_angles.setZero();
  EXPECT_EQ(s.tick().state, S::Error);  // home reached means nothing here
  EXPECT_EQ(s.tick(C::Reset).state, S::Ready);
  EXPECT_EQ(c.last_termination(), T::Error);
  // A fault in any state.
  for (const C start : {C::Stop, C::Recover, C::StartManualJoint}) {
    PcrCommander d;
    Script t(d);
    t.in.motor_angles << 1.0, 1.0;
    t.tick(start);
    t.in.fault = true;
    EXPECT_EQ(t.tick().state, S::Error) << to_string(start);
  }
}

TEST(PcrCommander, EveryTransitionAndTerminationCause) {
  PcrCommanderParameters p;
  p.hold_period = 0.5;
  p.recovery_timeout = 2.0;
  PcrCommander c(p);
  std::set<std::pair<S, S>> transitions;
  std::set<T> causes;
  std::size_t calls = 0;
  c.set_transition_callback([&](const PcrTransition& t) {
    ++calls;
    transitions.insert({t.from, t.to});
    causes.insert(t.cause);
  });
  Script s(c);
  auto move = [&](double seconds) {  // tracking normally: moving, tracker valid
    for (long k = 0; k < std::lround(seconds / kDt); ++k) {
      s.in.ee.x() += 1e-5;
      s.tick();
    }
  };
  // READY -> STOPPED -> READY.
  s.tick(C::Stop);
  s.tick(C::Release);
  // Reference run: starting -> holding -> tracking -> READY (TrackingFinished).
  s.tick(C::StartReference);
  s.in.goal = s.in.ee;
  s.tick();
  move(0.6);
  s.in.reference_finished = true;
  s.tick();
  s.in.reference_finished = false;
  // Random tracking: Success, then a stall (READY, Stalled).
  s.tick(C::StartRandomTracking);
  s.tick();
  s.in.goal = Eigen::Vector2d(0.1, 0.1);
  s.tick();
  s.run_while_state(6.0);
  // Manual task -> tracker lost -> RECOVER -> READY.
  s.tick(C::StartManualTask);
  s.in.tracker = PcrTrackerReading::Missing;
  for (int k = 0; k < 3; ++k) s.tick();
  s.in.tracker = PcrTrackerReading::Valid;
  s.in.motor_angles.setZero();
  s.tick();
  // Mode switches between all tracking states; user terminated; recovery.
  s.tick(C::StartManualJoint);
  s.in.joint_goal << 1.0, 1.0;
  s.tick(C::StartManualTask);
  s.tick(C::StartRandomTracking);
  s.tick(C::StartManualJoint);
  s.tick(C::StartReference);
  s.tick(C::StartRandomTracking);
  s.tick(C::StartReference);
  s.tick(C::StartManualTask);
  s.tick(C::StartReference);
  s.tick(C::StartManualJoint);
  s.tick(C::StartRandomTracking);
  s.tick(C::StartManualTask);
  s.tick(C::Terminate);
  s.tick(C::StartManualJoint);
  s.tick(C::Terminate);
  s.tick(C::StartReference);
  s.tick(C::Terminate);
  // From HOLDING and REFERENCE_TRACKING: a mode switch, stop, terminate, recover.
  s.in.goal = s.in.ee;
  s.tick(C::StartReference);
  s.tick();  // -> HOLDING
  s.tick(C::Stop);
  s.tick(C::Release);
  s.tick(C::StartReference);
  s.tick();
  s.tick(C::StartRandomTracking);
  s.tick(C::Terminate);
  s.tick(C::StartReference);
  s.tick();
  move(0.6);  // -> REFERENCE_TRACKING
  s.tick(C::Recover);
  s.tick();  // home (motor angles 0) -> READY
  s.tick(C::StartReference);
  s.tick();
  move(0.6);
  s.tick(C::StartManualTask);
  s.tick(C::Stop);
  s.tick(C::Release);
  // Failed recovery -> ERROR -> reset.
  s.in.motor_angles << 1.0, 1.0;
  s.tick(C::Recover);
  s.run_while_state(2.5);
  s.tick(C::Reset);
  // A fault.
  s.tick(C::StartRandomTracking);
  s.in.fault = true;
  s.tick();
  s.in.fault = false;
  s.tick(C::Reset);

  const std::vector<std::pair<S, S>> table3 = {
      {S::Ready, S::Stopped},
      {S::Stopped, S::Ready},
      {S::Ready, S::ReferenceStarting},
      {S::ReferenceStarting, S::Holding},
      {S::Holding, S::ReferenceTracking},
      {S::ReferenceTracking, S::Ready},
      {S::Ready, S::RandomTracking},
      {S::RandomTracking, S::RandomTracking},  // Success, the state stays
      {S::RandomTracking, S::Ready},
      {S::Ready, S::ManualTrackingTask},
      {S::ManualTrackingTask, S::Recover},
      {S::Recover, S::Ready},
      {S::Ready, S::ManualTrackingJoint},
      {S::ManualTrackingJoint, S::ManualTrackingTask},
      {S::ManualTrackingTask, S::RandomTracking},
      {S::RandomTracking, S::ManualTrackingJoint},
      {S::ManualTrackingJoint, S::ReferenceStarting},
      {S::ReferenceStarting, S::RandomTracking},
      {S::RandomTracking, S::ReferenceStarting},
      {S::ReferenceStarting, S::ManualTrackingTask},
      {S::ManualTrackingTask, S::ReferenceStarting},
      {S::ReferenceStarting, S::ManualTrackingJoint},
      {S::ManualTrackingJoint, S::RandomTracking},
      {S::ManualTrackingTask, S::Ready},
      {S::ManualTrackingJoint, S::Ready},
      {S::ReferenceStarting, S::Ready},
      {S::Holding, S::Stopped},
      {S::Holding, S::RandomTracking},
      {S::ReferenceTracking, S::Recover},
      {S::ReferenceTracking, S::ManualTrackingTask},
      {S::ManualTrackingTask, S::Stopped},
      {S::Ready, S::Recover},
      {S::Recover, S::Error},
      {S::Error, S::Ready},
      {S::RandomTracking, S::Error},
  };
  for (const auto& [from, to] : table3)
    EXPECT_TRUE(transitions.count({from, to})) << to_string(from) << " -> " << to_string(to);
  for (const T cause : {T::Success, T::Stalled, T::TrackerLost, T::Recovery, T::ModeSwitch,
                        T::UserTerminated, T::TrackingFinished, T::Error})
    EXPECT_TRUE(causes.count(cause)) << to_string(cause);
  EXPECT_EQ(c.state(), S::Ready);
  EXPECT_EQ(c.transitions_total(), calls);
}

TEST(PcrCommander, RingBufferKeepsTheLastTransitions) {
  PcrCommander c;
  Script s(c);
  const std::size_t n = PcrCommander::kLogCapacity + 10;
  for (std::size_t k = 0; k < n / 2; ++k) {
    s.tick(C::Stop);
    s.tick(C::Release);
  }
  EXPECT_EQ(c.transitions_total(), n);
  ASSERT_EQ(c.log_size(), PcrCommander::kLogCapacity);
  for (std::size_t i = 0; i < c.log_size(); ++i) {
    // Transition number n - 64 + i: even ones stop, odd ones release.
    const bool stop = (n - PcrCommander::kLogCapacity + i) % 2 == 0;
    EXPECT_EQ(c.log(i).to, stop ? S::Stopped : S::Ready) << i;
    if (i > 0) {
      EXPECT_GT(c.log(i).time, c.log(i - 1).time);
    }
  }
}

TEST(PcrCommander, Names) {
  std::set<std::string> names;
  for (const S st :
       {S::Error, S::Stopped, S::RandomTracking, S::ReferenceTracking, S::ReferenceStarting,
        S::ManualTrackingJoint, S::ManualTrackingTask, S::Recover, S::Ready, S::Holding})
    names.insert(to_string(st));
  EXPECT_EQ(names.size(), 10u);
  EXPECT_TRUE(names.count("MANUAL_TRACKING_JOINT"));
  EXPECT_STREQ(to_string(S::Ready), "READY");
  std::set<std::string> causes;
  for (const T t : {T::None, T::Success, T::Stalled, T::TrackerLost, T::Recovery, T::ModeSwitch,
                    T::UserTerminated, T::TrackingFinished, T::Error})
    causes.insert(to_string(t));
  EXPECT_EQ(causes.size(), 9u);
  EXPECT_STREQ(to_string(T::TrackerLost), "tracker lost");
  EXPECT_STREQ(to_string(PcrMotorMode::Recovery), "recovery");
  EXPECT_STREQ(to_string(PcrRobotControl::TaskSpace), "task space");
}

// --- Allocation-free updates ------------------------------------------------------------------

using PcrControlNoAllocation = test::NoAllocationTest;

TEST_F(PcrControlNoAllocation, Updates) {
  const PcrModel& model = pcr();
  DifferentialCcController cc(model);
  PrismaticPidParameters pp;
  pp.ki = 0.1;
  pp.kd = 0.01;
  PrismaticPidController pid(model, pp);
  PcrMotorController motor;
  PcrMotorPlant plant;
  PcrArmVector kappa(2);
  kappa << -2.0, 1.5;
  Eigen::Vector2d ee;
  ASSERT_EQ(model.forward(kappa, &ee), PcrFkStatus::Ok);
  double sink = 0.0;
  test::expect_no_allocation("DifferentialCcController::update", [&](int i) {
    const Eigen::Vector2d goal(0.1 + 1e-4 * i, 0.2);
    sink +=
        cc.update(ee, goal, (i % 2) ? kappa : PcrArmVector(PcrArmVector::Zero(2)), kDt).q_dot[0];
  });
  test::expect_no_allocation("PrismaticPidController::update", [&](int i) {
    sink += pid.update(ee, Eigen::Vector2d(0.1 + 1e-4 * i, 0.2), kappa, kDt).q_dot[1];
  });
  test::expect_no_allocation("PcrMotorController::update", [&](int i) {
    const PcrMotorMode mode = (i / 100) % 2 ? PcrMotorMode::Velocity : PcrMotorMode::Position;
    const double current =
        motor.update({mode, 1.0, 10.0}, plant.measured_position(), plant.velocity(), kDt);
    plant.step(current, 0.0, kDt);
    sink += current;
  });
  PcrCommander commander;
  int transitions = 0;
  commander.set_transition_callback([&](const PcrTransition&) { ++transitions; });
  PcrCommanderInput in;
  in.motor_angles = PcrArmVector::Zero(2);
  in.joint_goal = PcrArmVector::Zero(2);
  in.tracker = PcrTrackerReading::Valid;
  const C script[] = {C::StartRandomTracking, C::StartManualTask, C::Stop, C::Release,
                      C::StartReference,      C::Terminate};
  test::expect_no_allocation("PcrCommander::tick", [&](int i) {
    in.time = i * kDt;
    in.ee = Eigen::Vector2d(0.25, 0.5 + 1e-5 * i);
    in.command = (i % 10 == 0) ? script[(i / 10) % 6] : C::None;
    in.tracker = (i % 7 == 3) ? PcrTrackerReading::Missing : PcrTrackerReading::Valid;
    sink += static_cast<int>(commander.tick(in).state);
  });
  EXPECT_GT(transitions, 50);
  EXPECT_TRUE(std::isfinite(sink));
}

}  // namespace
}  // namespace trajcal
