// PCR motor unit plant (problems/pcr_motor.cpp): the analytic first-order response of J and b,
// the current clamp, the load through the gearbox, the steady state with Coulomb friction,
// encoder quantisation, the tendon play operator, parameter validation, and an
// allocation-free step().
#include <gtest/gtest.h>

#include <cmath>

#include "problems/error.hpp"
#include "problems/pcr_motor.hpp"
#include "problems/robot.hpp"
#include "tests/support/allocation_counter.hpp"

namespace trajcal {
namespace {

PcrMotorParameters linear_motor() {
  PcrMotorParameters p;
  p.coulomb_friction = 0.0;
  p.encoder_counts_per_rev = 0;
  return p;
}

TEST(PcrMotor, UnitConversions) {
  EXPECT_NEAR(pcr_units::rev_to_rad, 6.283185307179586, 1e-15);
  EXPECT_NEAR(pcr_units::krpm_to_rad_per_s, 104.7197551196598, 1e-12);
}

TEST(PcrMotor, ParametersFromRobot) {
  const PcrParameters pcr = load_pcr("pcr");
  const PcrMotorParameters p = pcr_motor_parameters(pcr);
  EXPECT_EQ(p.gear_ratio, pcr.gear_ratio);
  EXPECT_EQ(p.spindle_radius, pcr.spindle_radius);
  EXPECT_EQ(p.current_limit, 2.5);
  EXPECT_NO_THROW(p.validate());
}

TEST(PcrMotor, StepCurrentGivesFirstOrderVelocity) {
  const PcrMotorParameters p = linear_motor();
  PcrMotorPlant plant(p);
  const double i = 1.0, dt = 1e-3;
  const double tau = p.rotor_inertia / p.viscous_friction;
  const double v_inf = p.torque_constant * i / p.viscous_friction;
  for (int k = 1; k <= 3000; ++k) {
    plant.step(i, 0.0, dt);
    const double t = k * dt;
    const double v = v_inf * (1.0 - std::exp(-t / tau));
    const double q = v_inf * (t - tau * (1.0 - std::exp(-t / tau)));
    ASSERT_NEAR(plant.velocity(), v, 1e-4 * std::abs(v)) << "t = " << t;
    ASSERT_NEAR(plant.angle(), q, 1e-4 * std::abs(q)) << "t = " << t;
  }
  EXPECT_EQ(plant.current(), i);
  EXPECT_NEAR(plant.motor_torque(), p.torque_constant * i, 1e-15);
}

TEST(PcrMotor, CurrentClampsAtTheLimit) {
  const PcrMotorParameters p = linear_motor();
  PcrMotorPlant clamped(p), reference(p);
  for (int k = 0; k < 100; ++k) {
    clamped.step(10.0, 0.0, 1e-3);
    reference.step(p.current_limit, 0.0, 1e-3);
  }
  EXPECT_EQ(clamped.current(), 2.5);
  EXPECT_DOUBLE_EQ(clamped.velocity(), reference.velocity());
  clamped.step(-7.0, 0.0, 1e-3);
  EXPECT_EQ(clamped.current(), -2.5);
  clamped.step(std::nan(""), 0.0, 1e-3);
  EXPECT_EQ(clamped.current(), 0.0);
}

TEST(PcrMotor, LoadTorqueThroughTheGearbox) {
  for (const double efficiency : {1.0, 0.8}) {
    SCOPED_TRACE(efficiency);
    PcrMotorParameters p = linear_motor();
    p.gearbox_efficiency = efficiency;
    const double load = 0.5;  // N m at the spindle (tendon tension 45 N at r_m = 11 mm)
    // Static balance: k_t i = load / (G eta).
    const double i = load / (p.gear_ratio * efficiency * p.torque_constant);
    ASSERT_LT(i, p.current_limit);
    PcrMotorPlant plant(p, 1.0);
    for (int k = 0; k < 2000; ++k) plant.step(i, load, 1e-3);
    EXPECT_NEAR(plant.velocity(), 0.0, 1e-12);
    EXPECT_NEAR(plant.angle(), 1.0, 1e-12);
    // Unbalanced, the load back-drives the motor: initial q'' = -load / (G eta J).
    PcrMotorPlant free(p);
    const double dt = 1e-6;
    free.step(0.0, load, dt);
    EXPECT_NEAR(free.velocity() / dt, -load / (p.gear_ratio * efficiency * p.rotor_inertia),
                1e-3 * load / (p.gear_ratio * efficiency * p.rotor_inertia));
  }
}

TEST(PcrMotor, CoulombFrictionSteadyState) {
  PcrMotorParameters p;
  p.encoder_counts_per_rev = 0;
  PcrMotorPlant plant(p);
  const double i = 0.1;
  for (int k = 0; k < 20000; ++k) plant.step(i, 0.0, 1e-3);
  const double v = plant.velocity();
  // k_t i = b v + tau_c tanh(v / v_eps).
  EXPECT_NEAR(p.torque_constant * i,
              p.viscous_friction * v + p.coulomb_friction * std::tanh(v / p.coulomb_velocity),
              1e-9);
  EXPECT_NEAR(v, (p.torque_constant * i - p.coulomb_friction) / p.viscous_friction, 1e-3);
  // Below the Coulomb level the motor barely creeps.
  PcrMotorPlant weak(p);
  for (int k = 0; k < 2000; ++k) weak.step(0.5 * p.coulomb_friction / p.torque_constant, 0.0, 1e-3);
  EXPECT_LT(std::abs(weak.velocity()), p.coulomb_velocity);
}

TEST(PcrMotor, EncoderQuantisation) {
  PcrMotorParameters p;
  p.encoder_counts_per_rev = 4096;
  const double resolution = 2.0 * M_PI / 4096;
  PcrMotorPlant plant(p);
  for (const double q : {0.0, 1e-5, 0.3 * resolution, 0.7 * resolution, 1.0, -2.345, 100.0}) {
    plant.reset(q);
    const double m = plant.measured_position();
    EXPECT_LE(std::abs(m - q), 0.5 * resolution + 1e-12) << q;
    const double counts = m / resolution;
    EXPECT_NEAR(counts, std::round(counts), 1e-9) << q;
    EXPECT_EQ(plant.angle(), q);
  }
  plant.reset(0.3 * resolution);
  EXPECT_EQ(plant.measured_position(), 0.0);
  plant.reset(0.7 * resolution);
  EXPECT_NEAR(plant.measured_position(), resolution, 1e-15);
  p.encoder_counts_per_rev = 0;
  PcrMotorPlant exact(p, 0.123456789);
  EXPECT_EQ(exact.measured_position(), 0.123456789);
}

TEST(PcrMotor, PlayOperator) {
  const double w = 0.002;
  PlayOperator play(w, 0.0);
  EXPECT_DOUBLE_EQ(play.width(), w);
  // Inside the band the output does not move.
  for (const double x : {0.0005, 0.0009, -0.0009, 0.0}) {
    EXPECT_EQ(play.update(x), 0.0) << x;
    EXPECT_FALSE(play.engaged());
  }
  // Beyond half the width the output follows at the edge.
  EXPECT_NEAR(play.update(0.005), 0.004, 1e-15);
  EXPECT_TRUE(play.engaged());
  EXPECT_NEAR(play.update(0.006), 0.005, 1e-15);
  // Reversal: the output stays until the input has come back by the full width...
  EXPECT_NEAR(play.update(0.0051), 0.005, 1e-15);
  EXPECT_FALSE(play.engaged());
  EXPECT_NEAR(play.update(0.0041), 0.005, 1e-15);
  // ...and then lags the input by w / 2 on the other side: w behind the forward branch.
  EXPECT_NEAR(play.update(0.003), 0.004, 1e-15);
  EXPECT_TRUE(play.engaged());
  const double up = PlayOperator(w, 0.0).update(0.003);  // forward branch at the same input
  EXPECT_NEAR(play.output() - up, w, 1e-15);
  // Width 0 is the identity.
  PlayOperator none;
  EXPECT_EQ(none.update(0.3), 0.3);
  EXPECT_TRUE(none.engaged());
}

TEST(PcrMotor, TendonDeadZoneInThePlant) {
  PcrMotorParameters p = linear_motor();
  p.tendon_deadband = 0.001;  // the default slack model: a dead zone around straight
  const double per_rad = p.spindle_radius / p.gear_ratio;
  const double band_angle = p.tendon_deadband / per_rad;
  PcrMotorPlant plant(p);
  while (plant.angle() < 0.4 * band_angle) plant.step(0.05, 0.0, 1e-3);
  EXPECT_EQ(plant.tendon_displacement(), 0.0);
  EXPECT_FALSE(plant.tendon_engaged());
  while (plant.angle() < 2.0 * band_angle) plant.step(0.05, 0.0, 1e-3);
  EXPECT_TRUE(plant.tendon_engaged());
  EXPECT_NEAR(plant.effective_motor_angle(), plant.angle() - 0.5 * band_angle, 1e-9);
  // Unlike play, reversing does not leave the tendon behind: the output follows the motor back
  // at once (the bent arm pulls it) until the motor re-enters the band around straight.
  const double before = plant.effective_motor_angle(), turned_at = plant.angle();
  while (plant.angle() > turned_at - 1.0) plant.step(-0.05, 0.0, 1e-3);
  EXPECT_NEAR(plant.effective_motor_angle(), plant.angle() - 0.5 * band_angle, 1e-9);
  EXPECT_LT(plant.effective_motor_angle(), before);
  while (plant.angle() > -2.0 * band_angle) plant.step(-0.05, 0.0, 1e-3);
  EXPECT_NEAR(plant.effective_motor_angle(), plant.angle() + 0.5 * band_angle, 1e-9);
}

TEST(PcrMotor, TendonPlayInThePlant) {
  PcrMotorParameters p = linear_motor();
  p.tendon_deadband = 0.001;  // 1 mm of slack in total
  p.tendon_slack = PcrMotorParameters::TendonSlack::Play;
  const double per_rad = p.spindle_radius / p.gear_ratio;  // tendon metres per motor radian
  const double band_angle = p.tendon_deadband / per_rad;   // 5.8 rad
  PcrMotorPlant plant(p);
  EXPECT_EQ(plant.tendon_displacement(), 0.0);
  // Drive forward by less than half the band: the tendon does not move.
  while (plant.angle() < 0.4 * band_angle) plant.step(0.05, 0.0, 1e-3);
  EXPECT_EQ(plant.tendon_displacement(), 0.0);
  EXPECT_EQ(plant.effective_motor_angle(), 0.0);
  EXPECT_FALSE(plant.tendon_engaged());
  // Beyond it the tendon follows, half the band behind.
  while (plant.angle() < 2.0 * band_angle) plant.step(0.05, 0.0, 1e-3);
  EXPECT_TRUE(plant.tendon_engaged());
  EXPECT_NEAR(plant.tendon_displacement(), per_rad * plant.angle() - 0.5 * p.tendon_deadband,
              1e-15);
  EXPECT_NEAR(plant.effective_motor_angle(), plant.angle() - 0.5 * band_angle, 1e-9);
  // Without play the effective angle is the motor angle.
  PcrMotorPlant rigid(linear_motor());
  for (int k = 0; k < 100; ++k) rigid.step(0.1, 0.0, 1e-3);
  EXPECT_NEAR(rigid.effective_motor_angle(), rigid.angle(), 1e-12);
  EXPECT_NEAR(rigid.tendon_displacement(), per_rad * rigid.angle(), 1e-15);
  EXPECT_TRUE(rigid.tendon_engaged());
}

TEST(PcrMotor, RejectsBadParameters) {
  auto bad = [](auto mutate) {
    PcrMotorParameters p;
    mutate(p);
    return p;
  };
  EXPECT_THROW(PcrMotorPlant(bad([](PcrMotorParameters& p) { p.torque_constant = 0; })), Error);
  EXPECT_THROW(PcrMotorPlant(bad([](PcrMotorParameters& p) { p.rotor_inertia = -1; })), Error);
  EXPECT_THROW(PcrMotorPlant(bad([](PcrMotorParameters& p) { p.gearbox_efficiency = 1.5; })),
               Error);
  EXPECT_THROW(PcrMotorPlant(bad([](PcrMotorParameters& p) { p.tendon_deadband = -1e-3; })), Error);
  EXPECT_THROW(PcrMotorPlant(bad([](PcrMotorParameters& p) { p.encoder_counts_per_rev = -1; })),
               Error);
  try {
    PcrMotorPlant(bad([](PcrMotorParameters& p) { p.spindle_radius = std::nan(""); }));
    FAIL() << "no throw";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("spindle_radius"), std::string::npos) << e.what();
  }
}

using PcrMotorNoAllocation = test::NoAllocationTest;

TEST_F(PcrMotorNoAllocation, Step) {
  PcrMotorParameters p;
  p.tendon_deadband = 0.0005;
  PcrMotorPlant plant(p);
  double sink = 0.0;
  test::expect_no_allocation("PcrMotorPlant::step", [&](int i) {
    plant.step(std::sin(0.01 * i), 0.1 * std::cos(0.02 * i), 1e-3);
    sink += plant.measured_position() + plant.effective_motor_angle() + plant.velocity();
  });
  EXPECT_TRUE(std::isfinite(sink));
}

}  // namespace
}  // namespace trajcal
