// ODRI micro-driver protocol: codecs (exact byte layouts, Q24), OdriMaster against the
// simulated board in-process (simulated time only).
#include "hardware/odri_protocol.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include "hardware/simulated_drives.hpp"
#include "problems/error.hpp"

namespace trajcal::can {
namespace {

using odri::BoardMessage;
using odri::BoardMessageType;
using odri::CommandCode;
using odri::DecodeResult;

std::vector<std::uint8_t> bytes(const Frame& frame) {
  return std::vector<std::uint8_t>(frame.data.begin(), frame.data.begin() + frame.size);
}

TEST(OdriQ24, ExactValuesRoundingAndSaturation) {
  EXPECT_EQ(odri::to_q24(1.5).raw, 0x01800000);
  EXPECT_EQ(odri::to_q24(-0.25).raw, static_cast<std::int32_t>(0xFFC00000u));
  EXPECT_EQ(odri::to_q24(0.0).raw, 0);
  EXPECT_EQ(odri::to_q24(1.5).status, odri::Q24Status::Ok);
  EXPECT_DOUBLE_EQ(odri::from_q24(0x01800000), 1.5);
  EXPECT_EQ(odri::to_q24(0.5 / odri::kQ24Scale * 1.0001).raw, 1);  // rounds to nearest

  const odri::Q24 high = odri::to_q24(200.0), low = odri::to_q24(-200.0);
  EXPECT_EQ(high.raw, std::numeric_limits<std::int32_t>::max());
  EXPECT_EQ(high.status, odri::Q24Status::Saturated);
  EXPECT_EQ(low.raw, std::numeric_limits<std::int32_t>::min());
  EXPECT_EQ(low.status, odri::Q24Status::Saturated);
  EXPECT_EQ(odri::to_q24(std::numeric_limits<double>::infinity()).status,
            odri::Q24Status::Saturated);
  const odri::Q24 nan = odri::to_q24(std::nan(""));
  EXPECT_EQ(nan.status, odri::Q24Status::NotANumber);
  EXPECT_EQ(nan.raw, 0);

  std::mt19937 random(7);
  std::uniform_real_distribution<double> value(-127.9, 127.9);
  for (int i = 0; i < 1000; ++i) {
    const double v = value(random);
    EXPECT_NEAR(odri::from_q24(odri::to_q24(v).raw), v, 0.5 / odri::kQ24Scale);
  }
}

TEST(OdriCodec, CurrentReferenceLayoutIsBigEndianMotor1First) {
  Frame frame;
  ASSERT_TRUE(odri::encode_current_reference(1.5, -0.25, frame));
  EXPECT_EQ(frame.id, 0x005u);
  EXPECT_FALSE(frame.extended);
  EXPECT_EQ(bytes(frame),
            (std::vector<std::uint8_t>{0x01, 0x80, 0x00, 0x00, 0xFF, 0xC0, 0x00, 0x00}));

  Frame untouched;
  untouched.id = 0x7AB;
  EXPECT_FALSE(odri::encode_current_reference(std::nan(""), 0.0, untouched));
  EXPECT_FALSE(odri::encode_current_reference(0.0, std::nan(""), untouched));
  EXPECT_EQ(untouched.id, 0x7ABu);

  odri::HostMessage message;
  ASSERT_EQ(odri::decode_host_message(frame, message), DecodeResult::Ok);
  EXPECT_EQ(message.type, odri::HostMessage::Type::CurrentReference);
  EXPECT_DOUBLE_EQ(message.current[0], 1.5);
  EXPECT_DOUBLE_EQ(message.current[1], -0.25);
}

TEST(OdriCodec, CommandLayoutCodeHighWordValueLowWord) {
  const Frame frame = odri::encode_command({CommandCode::SetReceiveTimeout, 100});
  EXPECT_EQ(frame.id, 0x000u);
  EXPECT_EQ(bytes(frame),
            (std::vector<std::uint8_t>{0x00, 0x00, 0x00, 0x1E, 0x00, 0x00, 0x00, 0x64}));
  odri::HostMessage message;
  ASSERT_EQ(odri::decode_host_message(frame, message), DecodeResult::Ok);
  EXPECT_EQ(message.type, odri::HostMessage::Type::Command);
  EXPECT_EQ(message.command.code, CommandCode::SetReceiveTimeout);
  EXPECT_EQ(message.command.value, 100u);
  EXPECT_STREQ(odri::command_code_name(CommandCode::SendAll), "send all");
  EXPECT_EQ(static_cast<int>(CommandCode::EnableSystem), 0x01);
  EXPECT_EQ(static_cast<int>(CommandCode::EnableMotor2), 0x03);
  EXPECT_EQ(static_cast<int>(CommandCode::SendCurrent), 0x0C);
  EXPECT_EQ(static_cast<int>(CommandCode::SendAdc), 0x0F);
  EXPECT_EQ(static_cast<int>(CommandCode::SendEncoderIndex), 0x10);
  EXPECT_EQ(static_cast<int>(CommandCode::SendAll), 0x14);
  EXPECT_EQ(static_cast<int>(CommandCode::EnablePositionRolloverError), 0x1F);
}

TEST(OdriCodec, StatusBitLayoutAndErrorText) {
  odri::Status status;
  status.system_enabled = true;
  status.motor_enabled[0] = true;
  status.motor_ready[0] = true;
  status.motor_ready[1] = true;
  status.error = odri::ErrorCode::ReceiveTimeout;
  EXPECT_EQ(odri::encode_status_byte(status), 0x01 | 0x02 | 0x04 | 0x10 | (2 << 5));
  const Frame frame = odri::encode_status(status);
  EXPECT_EQ(frame.id, 0x010u);
  EXPECT_EQ(frame.size, 1);
  for (int byte = 0; byte < 256; ++byte) {
    const auto b = static_cast<std::uint8_t>(byte);
    EXPECT_EQ(odri::encode_status_byte(odri::decode_status_byte(b)), b);
  }
  EXPECT_STREQ(odri::error_code_text(odri::ErrorCode::ReceiveTimeout), "CAN receive timeout");
  EXPECT_STREQ(odri::error_code_text(odri::ErrorCode::PositionRollover), "position rollover");
}

TEST(OdriCodec, FeedbackUnitsAtTheBoundary) {
  Frame frame;
  ASSERT_TRUE(odri::encode_feedback(BoardMessageType::Position, 1.5 * odri::kRadPerRev,
                                    -2.0 * odri::kRadPerRev, frame));
  EXPECT_EQ(frame.id, 0x030u);
  EXPECT_EQ(bytes(frame),
            (std::vector<std::uint8_t>{0x01, 0x80, 0x00, 0x00, 0xFE, 0x00, 0x00, 0x00}));
  BoardMessage message;
  ASSERT_EQ(odri::decode_board_message(frame, message), DecodeResult::Ok);
  EXPECT_EQ(message.type, BoardMessageType::Position);
  EXPECT_NEAR(message.values[0], 1.5 * odri::kRadPerRev, 1e-6);
  EXPECT_NEAR(message.values[1], -2.0 * odri::kRadPerRev, 1e-6);

  ASSERT_TRUE(
      odri::encode_feedback(BoardMessageType::Velocity, odri::kRadPerSecondPerKrpm, 0.0, frame));
  EXPECT_EQ(frame.id, 0x040u);
  EXPECT_EQ(frame.data[0], 0x01);  // 1 krpm = 1.0 in Q24
  EXPECT_EQ(frame.data[1], 0x00);
  ASSERT_EQ(odri::decode_board_message(frame, message), DecodeResult::Ok);
  EXPECT_NEAR(message.values[0], 1000.0 * 2.0 * odri::kPi / 60.0, 1e-6);

  ASSERT_TRUE(odri::encode_feedback(BoardMessageType::Current, 2.0, -1.0, frame));
  EXPECT_EQ(frame.id, 0x020u);
  ASSERT_TRUE(odri::encode_feedback(BoardMessageType::Adc, 3.3, 0.0, frame));
  EXPECT_EQ(frame.id, 0x050u);
  ASSERT_TRUE(odri::encode_feedback(BoardMessageType::EncoderIndex, 0.0, 0.0, frame));
  EXPECT_EQ(frame.id, 0x060u);
  EXPECT_FALSE(odri::encode_feedback(BoardMessageType::Current, std::nan(""), 0.0, frame));
}

TEST(OdriCodec, MalformedAndForeignFramesAreClassified) {
  Frame frame;
  ASSERT_TRUE(odri::encode_feedback(BoardMessageType::Position, 1.0, 2.0, frame));
  BoardMessage message;
  Frame short_frame = frame;
  short_frame.size = 4;
  EXPECT_EQ(odri::decode_board_message(short_frame, message), DecodeResult::Malformed);
  Frame remote = frame;
  remote.remote = true;
  EXPECT_EQ(odri::decode_board_message(remote, message), DecodeResult::Malformed);
  Frame fd = frame;
  fd.fd = true;
  EXPECT_EQ(odri::decode_board_message(fd, message), DecodeResult::Malformed);
  Frame extended = frame;
  extended.extended = true;
  EXPECT_EQ(odri::decode_board_message(extended, message), DecodeResult::NotForUs);
  Frame other = frame;
  other.id = 0x123;
  EXPECT_EQ(odri::decode_board_message(other, message), DecodeResult::NotForUs);
  Frame empty_status = odri::encode_status({});
  empty_status.size = 0;
  EXPECT_EQ(odri::decode_board_message(empty_status, message), DecodeResult::Malformed);
  // A host frame is not a board message and vice versa.
  EXPECT_EQ(odri::decode_board_message(odri::encode_command({CommandCode::SendAll, 1}), message),
            DecodeResult::NotForUs);
  odri::HostMessage host;
  EXPECT_EQ(odri::decode_host_message(frame, host), DecodeResult::NotForUs);
}

TEST(OdriCodec, BoardIdOffsets) {
  EXPECT_EQ(odri::board_id_offset(0), 0u);
  EXPECT_EQ(odri::board_id_offset(2), 0x200u);
  EXPECT_THROW(odri::board_id_offset(8), Error);
  try {
    odri::board_id_offset(-1);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("board index -1"), std::string::npos) << e.what();
  }
  Frame frame;
  ASSERT_TRUE(odri::encode_feedback(BoardMessageType::Current, 1.0, 2.0, frame, 0x100));
  EXPECT_EQ(frame.id, 0x120u);
  BoardMessage message;
  EXPECT_EQ(odri::decode_board_message(frame, message, 0x100), DecodeResult::Ok);
  EXPECT_EQ(odri::decode_board_message(frame, message, 0x000), DecodeResult::NotForUs);
  EXPECT_EQ(odri::decode_board_message(frame, message, 0x200), DecodeResult::NotForUs);
}

TEST(OdriMasterConfig, RejectsBadFields) {
  OdriMasterConfig config;
  config.feedback_timeout = 0.0;
  EXPECT_THROW(OdriMaster{config}, Error);
  config = {};
  config.id_offset = 0x123;
  EXPECT_THROW(OdriMaster{config}, Error);
  config = {};
  config.current_limit = std::nan("");
  EXPECT_THROW(OdriMaster{config}, Error);
}

// --- Master <-> simulated board, in-process ----------------------------------------------------

struct CollectingSink : FrameSink {
  std::vector<Frame> frames;
  void emit(const Frame& frame) override { frames.push_back(frame); }
};

struct OdriRig {
  explicit OdriRig(OdriMasterConfig master_config = {}, SimulatedOdriBoardConfig board_config = {})
      : master(master_config), board(board_config) {}

  void cycle() {
    const double t = cycles * dt;
    master.update(t);
    Frame out[64];
    const int n = master.poll_outgoing(out, 64);
    for (int i = 0; i < n; ++i) {
      sent_by_master.push_back(out[i]);
      if (host_to_board) board.on_frame(out[i]);
    }
    sink.frames.clear();
    board.step(t, dt, sink);
    for (const Frame& frame : sink.frames) master.on_frame(frame);
    ++cycles;
  }
  template <class Done>
  bool run_until(Done done, double max_seconds) {
    const long last = cycles + static_cast<long>(max_seconds / dt);
    while (cycles < last) {
      cycle();
      if (done()) return true;
    }
    return false;
  }
  double time() const { return cycles * dt; }

  OdriMaster master;
  SimulatedOdriBoard board;
  CollectingSink sink;
  std::vector<Frame> sent_by_master;
  bool host_to_board = true;
  long cycles = 0;
  double dt = 1e-3;
};

TEST(OdriMaster, StartSequenceOrderAndBothReady) {
  OdriRig rig;
  rig.master.start(0.0);
  ASSERT_TRUE(rig.run_until([&] { return rig.master.state() == OdriMasterState::Running; }, 3.0))
      << rig.master.fault_reason();
  // enable system -> zero current -> send all -> enable motor 1 -> enable motor 2
  ASSERT_GE(rig.sent_by_master.size(), 5u);
  odri::HostMessage m;
  ASSERT_EQ(odri::decode_host_message(rig.sent_by_master[0], m), DecodeResult::Ok);
  EXPECT_EQ(m.command.code, CommandCode::EnableSystem);
  EXPECT_EQ(m.command.value, 1u);
  ASSERT_EQ(odri::decode_host_message(rig.sent_by_master[1], m), DecodeResult::Ok);
  EXPECT_EQ(m.type, odri::HostMessage::Type::CurrentReference);
  EXPECT_EQ(m.current[0], 0.0);
  ASSERT_EQ(odri::decode_host_message(rig.sent_by_master[2], m), DecodeResult::Ok);
  EXPECT_EQ(m.command.code, CommandCode::SendAll);
  ASSERT_EQ(odri::decode_host_message(rig.sent_by_master[3], m), DecodeResult::Ok);
  EXPECT_EQ(m.command.code, CommandCode::EnableMotor1);
  ASSERT_EQ(odri::decode_host_message(rig.sent_by_master[4], m), DecodeResult::Ok);
  EXPECT_EQ(m.command.code, CommandCode::EnableMotor2);

  const odri::Status& status = rig.master.feedback().status;
  EXPECT_TRUE(status.system_enabled);
  EXPECT_TRUE(status.motor_ready[0] && status.motor_ready[1]);
  EXPECT_GT(rig.master.feedback().position_frames, 0);
  EXPECT_EQ(rig.master.fault(), OdriFault::None);
}

TEST(OdriMaster, CurrentMovesTheMotorsAndStopZeroesCurrent) {
  OdriRig rig;
  rig.master.start(0.0);
  ASSERT_TRUE(rig.run_until([&] { return rig.master.state() == OdriMasterState::Running; }, 3.0));
  ASSERT_TRUE(rig.master.set_current_reference(0.5, -0.5));
  for (int i = 0; i < 200; ++i) rig.cycle();
  ASSERT_EQ(rig.master.state(), OdriMasterState::Running) << rig.master.fault_reason();
  EXPECT_NEAR(rig.board.motor(0).current(), 0.5, 1e-6);
  EXPECT_GT(rig.master.feedback().velocity[0], 1.0);
  EXPECT_LT(rig.master.feedback().velocity[1], -1.0);
  EXPECT_GT(rig.master.feedback().position[0], 0.1);
  EXPECT_NEAR(rig.master.feedback().position[0], rig.board.motor(0).angle(), 0.01);
  EXPECT_NEAR(rig.master.feedback().current[1], -0.5, 1e-6);

  // Host-side clamp.
  ASSERT_TRUE(rig.master.set_current_reference(50.0, 0.0));
  rig.cycle();
  EXPECT_NEAR(rig.board.current_reference()[0], rig.master.config().current_limit, 1e-6);

  rig.master.stop();
  rig.cycle();
  rig.cycle();
  EXPECT_EQ(rig.master.state(), OdriMasterState::Stopped);
  EXPECT_FALSE(rig.board.status().system_enabled);
  EXPECT_EQ(rig.board.current_reference()[0], 0.0);
  EXPECT_EQ(rig.board.motor(0).current(), 0.0);
  EXPECT_EQ(rig.board.motor(1).current(), 0.0);
}

TEST(OdriMaster, BoardReceiveTimeoutLatchesErrorAndMasterFaults) {
  OdriMasterConfig config;
  config.board_receive_timeout_ms = 10;
  OdriRig rig(config);
  rig.master.start(0.0);
  ASSERT_TRUE(rig.run_until([&] { return rig.master.state() == OdriMasterState::Running; }, 3.0));
  EXPECT_EQ(rig.board.receive_timeout_ms(), 10);
  ASSERT_TRUE(rig.master.set_current_reference(0.3, 0.3));
  for (int i = 0; i < 50; ++i) rig.cycle();
  EXPECT_EQ(rig.board.status().error, odri::ErrorCode::None);

  rig.host_to_board = false;  // the host's frames stop reaching the board
  for (int i = 0; i < 12; ++i) rig.cycle();
  EXPECT_EQ(rig.board.status().error, odri::ErrorCode::ReceiveTimeout);
  EXPECT_EQ(rig.board.motor(0).current(), 0.0);
  EXPECT_FALSE(rig.board.status().motor_enabled[0]);
  // The next 1 Hz status tells the master.
  ASSERT_TRUE(rig.run_until([&] { return rig.master.state() == OdriMasterState::Fault; }, 1.1));
  EXPECT_EQ(rig.master.fault(), OdriFault::BoardError);
  EXPECT_NE(rig.master.fault_reason().find("CAN receive timeout"), std::string::npos)
      << rig.master.fault_reason();
  EXPECT_NE(rig.master.fault_reason().find("odri board 0"), std::string::npos);
}

TEST(OdriMaster, FeedbackWatchdogFaultsAndStops) {
  OdriRig rig;
  rig.master.start(0.0);
  ASSERT_TRUE(rig.run_until([&] { return rig.master.state() == OdriMasterState::Running; }, 3.0));
  const double silent_from = rig.time();
  rig.board.drop_output_from(silent_from);
  ASSERT_TRUE(rig.run_until([&] { return rig.master.state() == OdriMasterState::Fault; }, 0.1));
  EXPECT_EQ(rig.master.fault(), OdriFault::FeedbackTimeout);
  EXPECT_LE(rig.time() - silent_from, rig.master.config().feedback_timeout + 3e-3);
  EXPECT_NE(rig.master.fault_reason().find("no position frame"), std::string::npos);
  rig.cycle();
  EXPECT_FALSE(rig.board.status().system_enabled);  // the stop sequence went out
}

TEST(OdriMaster, ReadyTimeoutHasAClearReason) {
  OdriMasterConfig config;
  config.ready_timeout = 1.5;
  SimulatedOdriBoardConfig board;
  board.ready_delay = 10.0;
  OdriRig rig(config, board);
  rig.master.start(0.0);
  ASSERT_TRUE(rig.run_until([&] { return rig.master.state() == OdriMasterState::Fault; }, 2.0));
  EXPECT_EQ(rig.master.fault(), OdriFault::ReadyTimeout);
  EXPECT_NE(rig.master.fault_reason().find("motor 1 not ready"), std::string::npos)
      << rig.master.fault_reason();
}

TEST(OdriMaster, NaNReferenceRefusedAndStops) {
  OdriRig rig;
  rig.master.start(0.0);
  ASSERT_TRUE(rig.run_until([&] { return rig.master.state() == OdriMasterState::Running; }, 3.0));
  ASSERT_TRUE(rig.master.set_current_reference(0.4, 0.4));
  rig.cycle();
  EXPECT_FALSE(rig.master.set_current_reference(std::nan(""), 0.0));
  EXPECT_EQ(rig.master.fault(), OdriFault::InvalidCommand);
  rig.cycle();
  EXPECT_FALSE(rig.board.status().system_enabled);
  EXPECT_EQ(rig.board.motor(0).current(), 0.0);
}

TEST(OdriMaster, TwoBoardsOnOneBusWithIdOffsets) {
  std::vector<OdriMaster> masters;
  std::vector<SimulatedOdriBoard> boards;
  for (int k = 0; k < 2; ++k) {
    OdriMasterConfig master_config;
    master_config.id_offset = odri::board_id_offset(k);
    masters.emplace_back(master_config);
    SimulatedOdriBoardConfig board_config;
    board_config.id_offset = odri::board_id_offset(k);
    boards.emplace_back(board_config);
    masters.back().start(0.0);
  }
  CollectingSink sink;
  const double dt = 1e-3;
  for (long cycle = 0; cycle < 3000; ++cycle) {
    const double t = cycle * dt;
    if (cycle == 1500) masters[1].set_current_reference(0.2, 0.0);
    std::vector<Frame> bus;  // everything sent this cycle, seen by everyone
    for (OdriMaster& master : masters) {
      master.update(t);
      Frame out[64];
      const int n = master.poll_outgoing(out, 64);
      bus.insert(bus.end(), out, out + n);
    }
    for (SimulatedOdriBoard& board : boards) {
      for (const Frame& frame : bus) board.on_frame(frame);
      sink.frames.clear();
      board.step(t, dt, sink);
      for (const Frame& frame : sink.frames)
        for (OdriMaster& master : masters) master.on_frame(frame);
    }
  }
  for (int k = 0; k < 2; ++k)
    ASSERT_EQ(masters[k].state(), OdriMasterState::Running) << masters[k].fault_reason();
  EXPECT_EQ(boards[0].motor(0).current(), 0.0);
  EXPECT_NEAR(boards[1].motor(0).current(), 0.2, 1e-6);
  EXPECT_GT(masters[1].feedback().position[0], 0.1);
  EXPECT_EQ(masters[0].feedback().position[0], 0.0);
  EXPECT_GT(masters[0].counters().not_for_us, 0);  // it saw board 1's frames and ignored them
  EXPECT_EQ(boards[0].counters().malformed, 0);
}

TEST(OdriMaster, PositionIsUnwrappedAcrossTheQ24Rollover) {
  OdriMaster master;
  Frame frame;
  ASSERT_TRUE(
      odri::encode_feedback(BoardMessageType::Position, 127.9 * odri::kRadPerRev, 0.0, frame));
  master.on_frame(frame);
  ASSERT_TRUE(
      odri::encode_feedback(BoardMessageType::Position, -127.9 * odri::kRadPerRev, 0.0, frame));
  master.on_frame(frame);
  EXPECT_NEAR(master.feedback().position[0] / odri::kRadPerRev, 128.1, 1e-5);
}

TEST(OdriMaster, MalformedAndUnknownFramesAreCountedNeverFatal) {
  OdriRig rig;
  rig.master.start(0.0);
  ASSERT_TRUE(rig.run_until([&] { return rig.master.state() == OdriMasterState::Running; }, 3.0));
  const long malformed_before = rig.master.counters().malformed;
  std::mt19937 random(42);
  std::uniform_int_distribution<int> id(0, 0x7FF), size(0, 8), byte(0, 255);
  for (int i = 0; i < 2000; ++i) {
    Frame frame;
    frame.id = static_cast<std::uint32_t>(id(random));
    if (i % 3 == 0) frame.id = 0x030;  // our position id with random sizes
    frame.size = static_cast<std::uint8_t>(size(random));
    for (auto& b : frame.data) b = static_cast<std::uint8_t>(byte(random));
    if (i % 7 == 0) frame.remote = true;
    BoardMessage board_message;
    odri::HostMessage host_message;
    // Only frames that are not valid messages: valid ones would legitimately change the state.
    if (odri::decode_board_message(frame, board_message) != DecodeResult::Ok)
      rig.master.on_frame(frame);
    if (odri::decode_host_message(frame, host_message) != DecodeResult::Ok)
      rig.board.on_frame(frame);
  }
  EXPECT_GT(rig.master.counters().malformed, malformed_before);
  EXPECT_GT(rig.master.counters().not_for_us, 0);
  for (int i = 0; i < 10; ++i) rig.cycle();
  EXPECT_EQ(rig.master.state(), OdriMasterState::Running) << rig.master.fault_reason();
}

}  // namespace
}  // namespace trajcal::can
