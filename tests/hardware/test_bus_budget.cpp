#include "hardware/bus_budget.hpp"

#include <gtest/gtest.h>

#include "hardware/can_frame.hpp"
#include "problems/error.hpp"

namespace trajcal::can {
namespace {

// Classic 11-bit frame: 47 + 8 s bits + floor((34 + 8 s - 1) / 4) stuff bits.
constexpr double kRpdo = 47 + 48 + (34 + 48 - 1) / 4;   // 115 (TPDO1 the same, 6 bytes)
constexpr double kTpdo2 = 47 + 64 + (34 + 64 - 1) / 4;  // 135 (velocity, current, torque)
constexpr double kTpdo2VelocityOnly = 47 + 32 + (34 + 32 - 1) / 4;  // 95
constexpr double kSync = 47 + (34 - 1) / 4;                         // 55
constexpr double kHeartbeat = 47 + 8 + (34 + 8 - 1) / 4;            // 65

TEST(BusBudget, OneNodeAtOneMegabitFits) {
  BusBudgetInput in;
  in.nodes = 1;
  const BusBudget b = compute_bus_budget(in);
  const double bits = 2 * kRpdo + kTpdo2 + kSync + 1e-3 / 0.02 * kHeartbeat;
  EXPECT_NEAR(b.bits_per_cycle, bits, 1e-9);
  EXPECT_NEAR(b.load, bits / 1e6 / 1e-3, 1e-9);  // 42.3 %
  EXPECT_EQ(b.tpdo2_bytes, 8);
  EXPECT_DOUBLE_EQ(b.frames_per_cycle_tx, 2);
  EXPECT_NEAR(b.frames_per_cycle_rx, 2.05, 1e-12);
  EXPECT_EQ(b.verdict, BusBudget::Verdict::Ok);
  EXPECT_NE(b.message.find("ok"), std::string::npos) << b.message;
}

// The torque feedback adds 4 bytes to each TPDO2 and no frame.
TEST(BusBudget, TorqueFeedbackCostsBytesNotFrames) {
  BusBudgetInput in;
  in.nodes = 4;
  const BusBudget with = compute_bus_budget(in);
  in.torque_feedback = false;
  const BusBudget without = compute_bus_budget(in);
  EXPECT_EQ(without.tpdo2_bytes, 4);
  EXPECT_DOUBLE_EQ(with.frames_per_cycle_rx, without.frames_per_cycle_rx);
  EXPECT_DOUBLE_EQ(with.frames_per_cycle_tx, without.frames_per_cycle_tx);
  EXPECT_NEAR(with.bits_per_cycle - without.bits_per_cycle, 4 * (kTpdo2 - kTpdo2VelocityOnly),
              1e-9);
  EXPECT_NE(with.message.find("torque feedback"), std::string::npos) << with.message;
}

TEST(BusBudget, WarnsAndRefuses) {
  BusBudgetInput in;
  in.nodes = 2;  // 791.5 bits per 1000: 79 %
  EXPECT_EQ(compute_bus_budget(in).verdict, BusBudget::Verdict::Warn)
      << compute_bus_budget(in).message;
  in.nodes = 3;  // 116 %
  const BusBudget refused = compute_bus_budget(in);
  EXPECT_EQ(refused.verdict, BusBudget::Verdict::Refuse);
  EXPECT_GT(refused.load, 1.0);
  EXPECT_NE(refused.message.find("refused"), std::string::npos);
}

// An 8-joint arm with this PDO mapping does not fit 1 kHz on one 1 Mbit/s bus; with torque
// feedback 250 Hz is a warning (77 %) and 200 Hz fits, without it 250 Hz fits (69 %).
TEST(BusBudget, EightJointArmNeedsSlowerCycle) {
  BusBudgetInput in;
  in.nodes = 8;
  EXPECT_EQ(compute_bus_budget(in).verdict, BusBudget::Verdict::Refuse);
  in.cycle_rate = 250;
  const BusBudget b = compute_bus_budget(in);
  EXPECT_NEAR(b.bits_per_cycle, 8 * (2 * kRpdo + kTpdo2) + kSync + 1.6 * kHeartbeat, 1e-9);
  EXPECT_EQ(b.verdict, BusBudget::Verdict::Warn) << b.message;
  in.cycle_rate = 200;
  EXPECT_EQ(compute_bus_budget(in).verdict, BusBudget::Verdict::Ok)
      << compute_bus_budget(in).message;
  in.cycle_rate = 250;
  in.torque_feedback = false;
  const BusBudget v = compute_bus_budget(in);
  EXPECT_NEAR(v.bits_per_cycle, 8 * (2 * kRpdo + kTpdo2VelocityOnly) + kSync + 1.6 * kHeartbeat,
              1e-9);
  EXPECT_EQ(v.verdict, BusBudget::Verdict::Ok) << v.message;
}

TEST(BusBudget, BadInputThrows) {
  BusBudgetInput in;
  in.nodes = 0;
  EXPECT_THROW(compute_bus_budget(in), Error);
  in.nodes = 2;
  in.bitrate = 0;
  EXPECT_THROW(compute_bus_budget(in), Error);
  in.bitrate = 1000000;
  in.cycle_rate = 0;
  EXPECT_THROW(compute_bus_budget(in), Error);
}

}  // namespace
}  // namespace trajcal::can
