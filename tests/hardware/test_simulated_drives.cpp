// Simulated drives: the ODRI board's motor model, frame rates and latched errors; the CiA 402
// drive's SDO server, NMT, heartbeat and injectable faults; determinism, no allocation per step;
// masters and drives over the virtual bus and over an SLCAN adapter emulated on a pty.
#include "hardware/simulated_drives.hpp"

#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <deque>
#include <map>
#include <memory>
#include <random>
#include <thread>
#include <vector>

#include "hardware/can_transport.hpp"
#include "hardware/cia402.hpp"
#include "hardware/odri_protocol.hpp"
#include "hardware/slcan_emulator.hpp"
#include "hardware/virtual_bus.hpp"
#include "problems/error.hpp"
#include "tests/support/allocation_counter.hpp"

// The counters live in tests/support/allocation_counter.cpp, which tests/CMakeLists.txt links
// only into the binaries it lists; without it these weak fallbacks say "off" and the
// no-allocation test skips.
namespace trajcal::test {
__attribute__((weak)) bool allocation_counting_enabled() {
  return false;
}
__attribute__((weak)) bool malloc_counting_enabled() {
  return false;
}
__attribute__((weak)) long operator_new_calls() {
  return 0;
}
__attribute__((weak)) long malloc_calls() {
  return 0;
}
}  // namespace trajcal::test

namespace trajcal::can {
namespace {

using canopen::SdoRequest;
using canopen::SdoResponse;
using cia402::PowerState;

struct CollectingSink : FrameSink {
  std::vector<Frame> frames;
  void emit(const Frame& frame) override { frames.push_back(frame); }
};

struct TransportSink : FrameSink {
  explicit TransportSink(Transport& transport) : transport(transport) {}
  void emit(const Frame& frame) override { transport.send(frame); }
  Transport& transport;
};

Frame odri_command(odri::CommandCode code, std::uint32_t value) {
  return odri::encode_command({code, value});
}

// --- ODRI board ------------------------------------------------------------------------------

SimulatedOdriBoardConfig frictionless_board() {
  SimulatedOdriBoardConfig config;
  config.motor.viscous_friction = 0.0;
  config.motor.coulomb_friction = 0.0;
  config.load_inertia = 0.01;  // at the gearbox output
  return config;
}

void enable_board(SimulatedOdriBoard& board) {
  board.on_frame(odri_command(odri::CommandCode::EnableSystem, 1));
  board.on_frame(odri_command(odri::CommandCode::SendAll, 1));
  board.on_frame(odri_command(odri::CommandCode::EnableMotor1, 1));
  board.on_frame(odri_command(odri::CommandCode::EnableMotor2, 1));
}

TEST(SimulatedOdriBoard, MotorGearboxLoadDynamics) {
  const SimulatedOdriBoardConfig config = frictionless_board();
  SimulatedOdriBoard board(config);
  CollectingSink sink;
  enable_board(board);
  Frame reference;
  ASSERT_TRUE(odri::encode_current_reference(1.0, 50.0, reference));  // motor 2 beyond the limit
  board.on_frame(reference);
  const double dt = 1e-3;
  for (int k = 0; k < 100; ++k) board.step(k * dt, dt, sink);
  const double gear = config.motor.gear_ratio;
  const double inertia = config.motor.rotor_inertia + config.load_inertia / (gear * gear);
  const double t = 0.1;
  // J q'' = k_t i, from rest
  EXPECT_NEAR(board.motor(0).velocity(), config.motor.torque_constant * 1.0 / inertia * t, 1e-6);
  EXPECT_NEAR(board.motor(0).angle(), 0.5 * config.motor.torque_constant / inertia * t * t, 1e-6);
  EXPECT_NEAR(board.motor(1).current(), config.motor.current_limit, 1e-12);  // saturated
}

// set_load_torque: a per-motor load at the spindle (the PCR's tendon tension x spindle radius),
// reaching the motor as load / G: half the motor torque halves the acceleration, the full motor
// torque holds the motor at rest; the other motor and the position frames see it too.
TEST(SimulatedOdriBoard, LoadTorqueOpposesTheMotorPerMotor) {
  const SimulatedOdriBoardConfig config = frictionless_board();
  SimulatedOdriBoard board(config);
  CollectingSink sink;
  enable_board(board);
  Frame reference;
  ASSERT_TRUE(odri::encode_current_reference(1.0, 1.0, reference));
  board.on_frame(reference);
  const double gear = config.motor.gear_ratio;
  const double kt = config.motor.torque_constant;
  const double inertia = config.motor.rotor_inertia + config.load_inertia / (gear * gear);
  const double hold = kt * 1.0 * gear;  // [N m] at the spindle that balances 1 A
  EXPECT_EQ(board.load_torque(1), 0.0);
  board.set_load_torque(1, 0.5 * hold);
  EXPECT_DOUBLE_EQ(board.load_torque(1), 0.5 * hold);
  EXPECT_EQ(board.load_torque(0), 0.0);
  const double dt = 1e-3;
  for (int k = 0; k < 100; ++k) board.step(k * dt, dt, sink);
  const double t = 0.1;
  EXPECT_NEAR(board.motor(0).velocity(), kt / inertia * t, 1e-6);        // unloaded
  EXPECT_NEAR(board.motor(1).velocity(), 0.5 * kt / inertia * t, 1e-6);  // half the torque left
  EXPECT_NEAR(board.motor(1).angle(), 0.25 * kt / inertia * t * t, 1e-6);
  EXPECT_NEAR(board.motor(1).current(), 1.0, 1e-12);  // the current loop is ideal
  // The full motor torque: motor 1 keeps its speed (no acceleration), motor 0 still speeds up.
  board.set_load_torque(1, hold);
  const double v0 = board.motor(0).velocity(), v1 = board.motor(1).velocity();
  for (int k = 100; k < 200; ++k) board.step(k * dt, dt, sink);
  EXPECT_NEAR(board.motor(1).velocity(), v1, 1e-9);
  EXPECT_NEAR(board.motor(0).velocity(), v0 + kt / inertia * t, 1e-6);
  // Beyond it the load drives the motor backwards; cleared, the motor accelerates again.
  board.set_load_torque(1, 3.0 * hold);
  for (int k = 200; k < 300; ++k) board.step(k * dt, dt, sink);
  EXPECT_NEAR(board.motor(1).velocity(), v1 - 2.0 * kt / inertia * t, 1e-6);
  board.set_load_torque(1, 0.0);
  const double v1b = board.motor(1).velocity();
  for (int k = 300; k < 400; ++k) board.step(k * dt, dt, sink);
  EXPECT_NEAR(board.motor(1).velocity(), v1b + kt / inertia * t, 1e-6);
  // It adds to the constant config.load_torque.
  SimulatedOdriBoardConfig preloaded = config;
  preloaded.load_torque = 0.25 * hold;
  SimulatedOdriBoard board2(preloaded);
  enable_board(board2);
  board2.on_frame(reference);
  board2.set_load_torque(0, 0.25 * hold);
  EXPECT_DOUBLE_EQ(board2.load_torque(0), 0.5 * hold);
  for (int k = 0; k < 100; ++k) board2.step(k * dt, dt, sink);
  EXPECT_NEAR(board2.motor(0).velocity(), 0.5 * kt / inertia * t, 1e-6);
  EXPECT_NEAR(board2.motor(1).velocity(), 0.75 * kt / inertia * t, 1e-6);
  EXPECT_THROW(board.set_load_torque(2, 0.0), Error);
  EXPECT_THROW(board.set_load_torque(0, std::nan("")), Error);
}

TEST(SimulatedOdriBoard, FrameRatesAndSendCommands) {
  SimulatedOdriBoard board;
  CollectingSink sink;
  const double dt = 1e-3;
  long k = 0;
  for (; k < 500; ++k) board.step(k * dt, dt, sink);  // power-up: status only
  std::map<std::uint32_t, int> ids;
  for (const Frame& frame : sink.frames) ++ids[frame.id];
  EXPECT_EQ(ids.size(), 1u);
  EXPECT_EQ(ids[odri::kStatusId], 1);

  board.on_frame(odri_command(odri::CommandCode::EnableSystem, 1));
  board.on_frame(odri_command(odri::CommandCode::SendPosition, 1));
  sink.frames.clear();
  for (long end = k + 100; k < end; ++k) board.step(k * dt, dt, sink);
  ids.clear();
  for (const Frame& frame : sink.frames) ++ids[frame.id];
  EXPECT_EQ(ids[odri::kPositionId], 100);
  EXPECT_EQ(ids.count(odri::kCurrentId), 0u);

  board.on_frame(odri_command(odri::CommandCode::SendAll, 1));
  sink.frames.clear();
  for (long end = k + 2000; k < end; ++k) board.step(k * dt, dt, sink);
  ids.clear();
  for (const Frame& frame : sink.frames) ++ids[frame.id];
  for (std::uint32_t id : {odri::kCurrentId, odri::kPositionId, odri::kVelocityId, odri::kAdcId,
                           odri::kEncoderIndexId})
    EXPECT_EQ(ids[id], 2000) << std::hex << id;  // 1 kHz
  EXPECT_EQ(ids[odri::kStatusId], 2);            // 1 Hz
  EXPECT_EQ(board.counters().frames_for_us, 3);
}

TEST(SimulatedOdriBoard, EncoderQuantisationInThePositionFrame) {
  SimulatedOdriBoardConfig config;
  config.initial_angle = {0.123456, -2.5};
  SimulatedOdriBoard board(config);
  CollectingSink sink;
  enable_board(board);
  board.step(0.0, 1e-3, sink);
  odri::BoardMessage message;
  bool seen = false;
  for (const Frame& frame : sink.frames) {
    if (odri::decode_board_message(frame, message) != odri::DecodeResult::Ok ||
        message.type != odri::BoardMessageType::Position)
      continue;
    seen = true;
    const double counts = message.values[0] / odri::kRadPerRev * 4096.0;
    EXPECT_NEAR(counts, std::round(counts), 1e-4);
    EXPECT_NEAR(message.values[0], 0.123456, odri::kRadPerRev / 4096.0);
    EXPECT_NEAR(message.values[1], -2.5, odri::kRadPerRev / 4096.0);
  }
  EXPECT_TRUE(seen);
}

TEST(SimulatedOdriBoard, RolloverWrapsOrLatchesTheError) {
  for (bool rollover_error : {false, true}) {
    SimulatedOdriBoardConfig config = frictionless_board();
    config.initial_angle = {127.999 * odri::kRadPerRev, 0.0};
    SimulatedOdriBoard board(config);
    CollectingSink sink;
    enable_board(board);
    if (rollover_error)
      board.on_frame(odri_command(odri::CommandCode::EnablePositionRolloverError, 1));
    Frame reference;
    ASSERT_TRUE(odri::encode_current_reference(2.0, 0.0, reference));
    board.on_frame(reference);
    for (int k = 0; k < 200; ++k) board.step(k * 1e-3, 1e-3, sink);
    ASSERT_GT(board.motor(0).angle(), 128.0 * odri::kRadPerRev);
    if (rollover_error) {
      EXPECT_EQ(board.status().error, odri::ErrorCode::PositionRollover);
      EXPECT_EQ(board.motor(0).current(), 0.0);
    } else {
      EXPECT_EQ(board.status().error, odri::ErrorCode::None);
      odri::BoardMessage message;
      double last = 0.0;
      for (const Frame& frame : sink.frames)
        if (odri::decode_board_message(frame, message) == odri::DecodeResult::Ok &&
            message.type == odri::BoardMessageType::Position)
          last = message.values[0];
      EXPECT_LT(last, 0.0);  // wrapped like Q24, into [-128, 128) rev
      EXPECT_GE(last, -128.0 * odri::kRadPerRev);
    }
  }
}

TEST(SimulatedOdriBoard, ReceiveTimeoutLatchesAndDisableClears) {
  SimulatedOdriBoard board;
  CollectingSink sink;
  enable_board(board);
  board.on_frame(odri_command(odri::CommandCode::SetReceiveTimeout, 5));
  long k = 0;
  for (; k < 100; ++k) {  // fed every cycle: no error
    Frame reference;
    ASSERT_TRUE(odri::encode_current_reference(0.2, 0.2, reference));
    board.on_frame(reference);
    board.step(k * 1e-3, 1e-3, sink);
  }
  EXPECT_EQ(board.status().error, odri::ErrorCode::None);
  EXPECT_TRUE(board.status().motor_ready[0]);
  for (long end = k + 7; k < end; ++k) board.step(k * 1e-3, 1e-3, sink);
  EXPECT_EQ(board.status().error, odri::ErrorCode::ReceiveTimeout);
  EXPECT_FALSE(board.status().motor_enabled[0]);
  board.step(k * 1e-3, 1e-3, sink);
  EXPECT_EQ(board.motor(0).current(), 0.0);
  // The error is in the status frame.
  sink.frames.clear();
  for (long end = k + 1001; k < end; ++k) board.step(k * 1e-3, 1e-3, sink);
  odri::BoardMessage message;
  bool seen = false;
  for (const Frame& frame : sink.frames)
    if (odri::decode_board_message(frame, message) == odri::DecodeResult::Ok &&
        message.type == odri::BoardMessageType::Status) {
      EXPECT_EQ(message.status.error, odri::ErrorCode::ReceiveTimeout);
      seen = true;
    }
  EXPECT_TRUE(seen);
  board.on_frame(odri_command(odri::CommandCode::EnableSystem, 0));
  EXPECT_EQ(board.status().error, odri::ErrorCode::None);
}

TEST(SimulatedOdriBoard, MalformedFramesAreCountedAndIgnored) {
  SimulatedOdriBoard board;
  CollectingSink sink;
  Frame bad = odri_command(odri::CommandCode::EnableSystem, 1);
  bad.size = 3;
  board.on_frame(bad);
  Frame unknown = odri_command(static_cast<odri::CommandCode>(0x55), 1);
  board.on_frame(unknown);
  Frame other;
  other.id = 0x7FF;
  board.on_frame(other);
  board.step(0.0, 1e-3, sink);
  EXPECT_FALSE(board.status().system_enabled);
  EXPECT_EQ(board.counters().malformed, 1);
  EXPECT_EQ(board.counters().unknown, 1);
  EXPECT_EQ(board.counters().frames_seen, 3);
}

TEST(SimulatedDrives, DeterministicFrameSequences) {
  auto run = [] {
    SimulatedOdriBoard board;
    CollectingSink sink;
    enable_board(board);
    Frame reference;
    odri::encode_current_reference(0.7, -0.3, reference);
    board.on_frame(reference);
    for (int k = 0; k < 300; ++k) board.step(k * 1e-3, 1e-3, sink);
    return sink.frames;
  };
  const std::vector<Frame> a = run(), b = run();
  ASSERT_EQ(a.size(), b.size());
  for (std::size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a[i].id, b[i].id);
    EXPECT_EQ(a[i].data, b[i].data);
  }
}

// --- CiA 402 drive ---------------------------------------------------------------------------

SimulatedCia402DriveConfig drive_config(int node = 1) {
  SimulatedCia402DriveConfig config;
  config.node_id = node;
  config.motor = SimulatedCia402Drive::default_motor();
  return config;
}

// Drives one SimulatedCia402Drive by hand: SDO requests get their reply from the next step.
struct DriveBench {
  explicit DriveBench(SimulatedCia402DriveConfig config = drive_config()) : drive(config) {
    step();  // boot-up
  }
  void step() {
    sink.frames.clear();
    drive.step(cycles * dt, dt, sink);
    ++cycles;
  }
  SdoResponse sdo(const SdoRequest& request) {
    drive.on_frame(canopen::encode_sdo_request(node(), request));
    step();
    for (const Frame& frame : sink.frames) {
      SdoResponse response;
      if (canopen::decode_sdo_response(frame, node(), response) == canopen::DecodeResult::Ok)
        return response;
    }
    ADD_FAILURE() << "no SDO response";
    return {};
  }
  SdoResponse write(std::uint16_t index, std::uint8_t sub, std::uint32_t value, std::uint8_t size) {
    return sdo({SdoRequest::Kind::Download, index, sub, value, size});
  }
  SdoResponse read(std::uint16_t index, std::uint8_t sub = 0) {
    return sdo({SdoRequest::Kind::Upload, index, sub, 0, 4});
  }
  int node() const { return node_id; }

  SimulatedCia402Drive drive;
  CollectingSink sink;
  int node_id = 1;
  long cycles = 0;
  double dt = 1e-3;
};

void expect_abort(const SdoResponse& response, std::uint32_t code, const char* text) {
  EXPECT_EQ(response.kind, SdoResponse::Kind::Abort);
  EXPECT_EQ(response.abort_code, code) << std::hex << response.abort_code;
  EXPECT_STREQ(canopen::sdo_abort_text(response.abort_code), text);
}

TEST(SimulatedCia402Drive, BootUpMessageAndPreOperational) {
  SimulatedCia402Drive drive(drive_config(5));
  CollectingSink sink;
  drive.step(0.0, 1e-3, sink);
  ASSERT_EQ(sink.frames.size(), 1u);
  EXPECT_EQ(sink.frames[0].id, 0x705u);
  EXPECT_EQ(sink.frames[0].data[0], 0x00);
  EXPECT_EQ(drive.nmt_state(), canopen::NmtState::PreOperational);
  EXPECT_EQ(drive.power_state(), PowerState::SwitchOnDisabled);
  // PDOs and SYNC are ignored outside operational.
  drive.on_frame(canopen::encode_sync());
  sink.frames.clear();
  drive.step(1e-3, 1e-3, sink);
  EXPECT_TRUE(sink.frames.empty());
}

TEST(SimulatedCia402Drive, SdoServerAbortsWithTheRightCodes) {
  DriveBench bench;
  namespace abort = canopen::sdo_abort;
  expect_abort(bench.read(0x2000), abort::kObjectDoesNotExist,
               "object does not exist in the object dictionary");
  expect_abort(bench.write(0x2000, 0, 1, 4), abort::kObjectDoesNotExist,
               "object does not exist in the object dictionary");
  expect_abort(bench.write(cia402::kStatusword, 0, 1, 2), abort::kReadOnly,
               "attempt to write a read only object");
  expect_abort(bench.write(cia402::kModesOfOperation, 0, 8, 2), abort::kLengthMismatch,
               "data type does not match, length of service parameter does not match");
  expect_abort(bench.write(cia402::kModesOfOperation, 0, 6, 1), abort::kInvalidValue,
               "invalid value for parameter");
  expect_abort(bench.read(cia402::kControlword, 1), abort::kSubindexDoesNotExist,
               "sub-index does not exist");
  // Mapping: only the fixed one, and only while sub 0 is 0.
  expect_abort(bench.write(cia402::kRpdo1Mapping, 1, 0x60400010, 4), abort::kDeviceState,
               "data cannot be transferred or stored to the application because of the present "
               "device state");
  EXPECT_EQ(bench.write(cia402::kRpdo1Mapping, 0, 0, 1).kind, SdoResponse::Kind::DownloadAck);
  expect_abort(bench.write(cia402::kRpdo1Mapping, 1, 0x60410010, 4), abort::kCannotBeMapped,
               "object cannot be mapped to the PDO");
  EXPECT_EQ(bench.write(cia402::kRpdo1Mapping, 1, 0x60400010, 4).kind,
            SdoResponse::Kind::DownloadAck);
  expect_abort(bench.write(cia402::kRpdo1Mapping, 0, 3, 1), abort::kMappingTooLong,
               "the number and length of the objects to be mapped would exceed PDO length");
  EXPECT_EQ(bench.write(cia402::kRpdo1Mapping, 0, 2, 1).kind, SdoResponse::Kind::DownloadAck);
  // Segmented transfer: not supported.
  Frame segmented = canopen::encode_sdo_request(1, {SdoRequest::Kind::Download, 0x6040, 0, 0, 4});
  segmented.data[0] = 0x21;
  bench.drive.on_frame(segmented);
  bench.step();
  ASSERT_EQ(bench.sink.frames.size(), 1u);
  SdoResponse response;
  ASSERT_EQ(canopen::decode_sdo_response(bench.sink.frames[0], 1, response),
            canopen::DecodeResult::Ok);
  expect_abort(response, abort::kCommandSpecifierInvalid,
               "client/server command specifier not valid or unknown");
}

TEST(SimulatedCia402Drive, SdoReadsAndStateMachineThroughTheControlword) {
  SimulatedCia402DriveConfig config = drive_config();
  config.initial_position = 1.0;
  DriveBench bench(config);
  SdoResponse r = bench.read(cia402::kStatusword);
  EXPECT_EQ(r.kind, SdoResponse::Kind::UploadData);
  EXPECT_EQ(r.size, 2);
  EXPECT_EQ(cia402::decode_statusword(static_cast<std::uint16_t>(r.value)),
            PowerState::SwitchOnDisabled);
  r = bench.read(cia402::kPositionActual);
  EXPECT_NEAR(static_cast<std::int32_t>(r.value), 1.0 * config.counts_per_radian, 1.0);
  EXPECT_EQ(bench.read(cia402::kTpdo1Mapping, 2).value, 0x60640020u);
  EXPECT_EQ(bench.read(cia402::kTpdo2Mapping, 0).value, 1u);

  EXPECT_EQ(bench.write(cia402::kModesOfOperation, 0, 8, 1).kind, SdoResponse::Kind::DownloadAck);
  EXPECT_EQ(bench.read(cia402::kModesOfOperationDisplay).value, 8u);
  bench.write(cia402::kControlword, 0, 0x06, 2);
  EXPECT_EQ(bench.drive.power_state(), PowerState::ReadyToSwitchOn);
  bench.write(cia402::kControlword, 0, 0x07, 2);
  EXPECT_EQ(bench.drive.power_state(), PowerState::SwitchedOn);
  bench.write(cia402::kControlword, 0, 0x0F, 2);
  EXPECT_EQ(bench.drive.power_state(), PowerState::OperationEnabled);
  bench.write(cia402::kControlword, 0, 0x07, 2);  // disable operation
  EXPECT_EQ(bench.drive.power_state(), PowerState::SwitchedOn);
  bench.write(cia402::kControlword, 0, 0x00, 2);  // disable voltage
  EXPECT_EQ(bench.drive.power_state(), PowerState::SwitchOnDisabled);
  bench.write(cia402::kControlword, 0, 0x0F, 2);  // not a transition from here
  EXPECT_EQ(bench.drive.power_state(), PowerState::SwitchOnDisabled);

  // Fault reset acts on the rising edge only.
  bench.drive.inject_fault_at(0.0, 0x5530);
  bench.step();
  EXPECT_EQ(bench.drive.power_state(), PowerState::Fault);
  EXPECT_EQ(bench.read(cia402::kErrorCode).value, 0x5530u);
  bench.write(cia402::kControlword, 0, 0x80, 2);
  EXPECT_EQ(bench.drive.power_state(), PowerState::SwitchOnDisabled);
}

TEST(SimulatedCia402Drive, HeartbeatPeriodAndNmt) {
  DriveBench bench(drive_config(3));
  bench.node_id = 3;
  EXPECT_EQ(bench.write(cia402::kHeartbeatTime, 0, 20, 2).kind, SdoResponse::Kind::DownloadAck);
  int heartbeats = 0;
  for (int k = 0; k < 1000; ++k) {
    bench.step();
    for (const Frame& frame : bench.sink.frames)
      if (frame.id == 0x703) {
        ++heartbeats;
        EXPECT_EQ(frame.data[0], 0x7F);  // pre-operational
      }
  }
  EXPECT_NEAR(heartbeats, 50, 1);
  bench.drive.on_frame(canopen::encode_nmt(canopen::NmtCommand::Start, 3));
  EXPECT_EQ(bench.drive.nmt_state(), canopen::NmtState::Operational);
  bench.drive.on_frame(canopen::encode_nmt(canopen::NmtCommand::Stop, 0));
  EXPECT_EQ(bench.drive.nmt_state(), canopen::NmtState::Stopped);
  bench.drive.on_frame(canopen::encode_nmt(canopen::NmtCommand::ResetCommunication, 3));
  bench.step();
  ASSERT_FALSE(bench.sink.frames.empty());
  EXPECT_EQ(bench.sink.frames[0].id, 0x703u);  // boot-up again
  EXPECT_EQ(bench.sink.frames[0].data[0], 0x00);
  EXPECT_EQ(bench.drive.heartbeat_period_ms(), 0);  // communication parameters reset
}

// Operational, Operation enabled in CSP by SDO; then SYNC + RPDO cycles.
void enable_csp(DriveBench& bench) {
  bench.write(cia402::kModesOfOperation, 0, 8, 1);
  bench.drive.on_frame(canopen::encode_nmt(canopen::NmtCommand::Start, bench.node_id));
  for (std::uint16_t word : {0x06, 0x07, 0x0F}) bench.write(cia402::kControlword, 0, word, 2);
  ASSERT_EQ(bench.drive.power_state(), PowerState::OperationEnabled);
}

std::vector<std::int32_t> tpdo_positions_of_a_ramp(int delay_cycles) {
  DriveBench bench;
  bench.drive.delay_feedback_cycles(delay_cycles);
  enable_csp(bench);
  std::vector<std::int32_t> positions;
  for (int k = 0; k < 200; ++k) {
    const double target = 0.001 * k;  // 1 rad/s
    bench.drive.on_frame(cia402::encode_rpdo1(
        1, {0x0F, cia402::radians_to_counts(target, drive_config().counts_per_radian)}));
    bench.drive.on_frame(canopen::encode_sync());
    bench.step();
    for (const Frame& frame : bench.sink.frames) {
      cia402::Tpdo1 pdo;
      if (cia402::decode_tpdo1(frame, 1, pdo) == canopen::DecodeResult::Ok)
        positions.push_back(pdo.position_actual);
    }
  }
  return positions;
}

TEST(SimulatedCia402Drive, DelayedFeedbackArrivesKCyclesLate) {
  const std::vector<std::int32_t> prompt = tpdo_positions_of_a_ramp(0);
  const std::vector<std::int32_t> late = tpdo_positions_of_a_ramp(3);
  ASSERT_EQ(prompt.size(), 200u);
  ASSERT_EQ(late.size(), 197u);  // the first three SYNCs get nothing
  for (std::size_t i = 0; i < late.size(); ++i) EXPECT_EQ(late[i], prompt[i]);
  EXPECT_GT(prompt.back(), 30000);  // it did move (0.2 rad = 33370 counts)
  EXPECT_THROW(SimulatedCia402Drive(drive_config()).delay_feedback_cycles(99), Error);
}

TEST(SimulatedCia402Drive, MalformedFramesAreCountedAndIgnored) {
  DriveBench bench;
  enable_csp(bench);
  Frame short_rpdo = cia402::encode_rpdo1(1, {0x00, 0});
  short_rpdo.size = 5;
  bench.drive.on_frame(short_rpdo);
  Frame short_sdo = canopen::encode_sdo_request(1, {SdoRequest::Kind::Upload, 0x6041, 0, 0, 4});
  short_sdo.size = 4;
  bench.drive.on_frame(short_sdo);
  Frame remote_nmt = canopen::encode_nmt(canopen::NmtCommand::ResetNode, 1);
  remote_nmt.remote = true;
  remote_nmt.size = 0;
  bench.drive.on_frame(remote_nmt);
  bench.step();
  EXPECT_EQ(bench.drive.counters().malformed, 3);
  EXPECT_EQ(bench.drive.power_state(), PowerState::OperationEnabled);
  EXPECT_EQ(bench.drive.nmt_state(), canopen::NmtState::Operational);
  std::mt19937 random(11);
  std::uniform_int_distribution<int> id(0, 0x7FF), size(0, 8), byte(0, 255);
  for (int i = 0; i < 3000; ++i) {
    Frame frame;
    frame.id = static_cast<std::uint32_t>(id(random));
    if (frame.id == 0x000 || frame.id == 0x201 || frame.id == 0x601) continue;  // valid-looking
    frame.size = static_cast<std::uint8_t>(size(random));
    for (auto& b : frame.data) b = static_cast<std::uint8_t>(byte(random));
    bench.drive.on_frame(frame);
  }
  bench.step();
  EXPECT_EQ(bench.drive.power_state(), PowerState::OperationEnabled);
}

// The torque-feedback objects: rated current / torque, gear ratio, torque / current actual, and
// the 3-entry TPDO2 mapping next to the 1-entry power-on default.
TEST(SimulatedCia402Drive, TorqueFeedbackObjectsAndTpdo2Mapping) {
  DriveBench bench;
  EXPECT_EQ(bench.read(cia402::kMotorRatedCurrent).value, 5000u);  // mA
  EXPECT_EQ(bench.read(cia402::kMotorRatedTorque).value, 250u);    // mN m = 0.05 N m/A x 5 A
  EXPECT_EQ(bench.read(cia402::kGearRatio, 0).value, 2u);
  EXPECT_EQ(bench.read(cia402::kGearRatio, 1).value, 100u);
  EXPECT_EQ(bench.read(cia402::kGearRatio, 2).value, 1u);
  EXPECT_EQ(bench.read(cia402::kTorqueActual).size, 2);
  namespace abort = canopen::sdo_abort;
  expect_abort(bench.write(cia402::kMotorRatedTorque, 0, 1, 4), abort::kReadOnly,
               "attempt to write a read only object");
  expect_abort(bench.read(cia402::kGearRatio, 3), abort::kSubindexDoesNotExist,
               "sub-index does not exist");
  EXPECT_EQ(bench.write(cia402::kTpdo2Mapping, 0, 0, 1).kind, SdoResponse::Kind::DownloadAck);
  EXPECT_EQ(bench.write(cia402::kTpdo2Mapping, 2, 0x60780010, 4).kind,
            SdoResponse::Kind::DownloadAck);
  expect_abort(bench.write(cia402::kTpdo2Mapping, 3, 0x60780010, 4), abort::kCannotBeMapped,
               "object cannot be mapped to the PDO");
  expect_abort(bench.write(cia402::kTpdo2Mapping, 0, 2, 1), abort::kMappingTooLong,
               "the number and length of the objects to be mapped would exceed PDO length");
  EXPECT_EQ(bench.write(cia402::kTpdo2Mapping, 0, 3, 1).kind, SdoResponse::Kind::DownloadAck);
  EXPECT_EQ(bench.read(cia402::kTpdo2Mapping, 3).value, 0x60770010u);
  enable_csp(bench);
  bench.drive.on_frame(canopen::encode_sync());
  bench.step();
  bool found = false;
  for (const Frame& frame : bench.sink.frames) {
    cia402::Tpdo2 pdo;
    if (cia402::decode_tpdo2(frame, 1, pdo) != canopen::DecodeResult::Ok) continue;
    found = true;
    EXPECT_EQ(frame.size, 8);
    EXPECT_TRUE(pdo.has_torque);
  }
  EXPECT_TRUE(found);
}

struct TorqueRun {
  std::vector<double> t, error, current, torque_actual, position;
};

// Holds position 0 in CSP while an external torque steps in at 0.1 s; the 3-entry TPDO2.
TorqueRun hold_against_external_torque(double torque, bool brake_disabled_run = false) {
  SimulatedCia402DriveConfig config = drive_config();
  config.holding_brake = brake_disabled_run;
  DriveBench bench(config);
  bench.write(cia402::kTpdo2Mapping, 0, 0, 1);
  for (std::uint8_t sub = 1; sub <= 3; ++sub)
    bench.write(cia402::kTpdo2Mapping, sub, cia402::kTpdo2Entries[sub - 1], 4);
  bench.write(cia402::kTpdo2Mapping, 0, 3, 1);
  if (brake_disabled_run)  // operational (TPDOs on SYNC) but never enabled: the brake holds
    bench.drive.on_frame(canopen::encode_nmt(canopen::NmtCommand::Start, bench.node_id));
  else
    enable_csp(bench);
  bench.drive.apply_external_torque(0.1 + bench.cycles * bench.dt, torque);
  const double start = bench.cycles * bench.dt;
  TorqueRun run;
  const double rated_current = 5.0, rated_torque = 0.25;
  for (int k = 0; k < 400; ++k) {
    bench.drive.on_frame(cia402::encode_rpdo1(1, {0x0F, 0}));
    bench.drive.on_frame(canopen::encode_sync());
    bench.step();
    for (const Frame& frame : bench.sink.frames) {
      cia402::Tpdo2 pdo;
      if (cia402::decode_tpdo2(frame, 1, pdo) != canopen::DecodeResult::Ok) continue;
      run.t.push_back(bench.cycles * bench.dt - start);
      run.error.push_back(-bench.drive.position());
      run.position.push_back(bench.drive.position());
      run.current.push_back(1e-3 * pdo.current_actual * rated_current);
      run.torque_actual.push_back(1e-3 * pdo.torque_actual * rated_torque);
    }
  }
  return run;
}

// A real external torque on the joint: the drive's loop reacts as a real one does — the
// following error grows, then the integrator takes over; the current rises until the motor
// torque k_t i G balances the external torque (+ friction); TPDO2 reports it.
TEST(SimulatedCia402Drive, ExternalTorqueMovesTheLoopAndShowsInTheTorqueActual) {
  const TorqueRun quiet = hold_against_external_torque(0.0);
  const TorqueRun push = hold_against_external_torque(20.0);  // N m at the joint
  ASSERT_EQ(push.t.size(), 400u);
  double max_quiet_error = 0.0, max_push_error = 0.0;
  for (std::size_t k = 0; k < quiet.t.size(); ++k)
    max_quiet_error = std::max(max_quiet_error, std::abs(quiet.error[k]));
  for (std::size_t k = 0; k < push.t.size(); ++k)
    max_push_error = std::max(max_push_error, std::abs(push.error[k]));
  EXPECT_LT(max_quiet_error, 1e-5);
  EXPECT_GT(max_push_error, 20 * max_quiet_error + 1e-5);
  // Pushed towards +: the joint yields in +, then the loop pulls back.
  EXPECT_GT(*std::max_element(push.position.begin(), push.position.end()), 1e-5);
  EXPECT_LT(std::abs(push.error.back()), 0.2 * max_push_error);
  // Before the push nothing; at the end -20 N m / (k_t G) = -4 A holds it (friction at rest
  // aside: tanh(0) = 0).
  EXPECT_NEAR(push.current[50], 0.0, 0.01);
  EXPECT_NEAR(push.current.back(), -20.0 / (0.05 * 100.0), 0.05);
  EXPECT_NEAR(push.torque_actual.back() * 100.0, -20.0, 0.1);  // motor torque x G
  // The torque steps in at 0.1 s: no current before, a current within a few cycles after.
  for (std::size_t k = 0; k < push.t.size(); ++k) {
    if (push.t[k] < 0.099) {
      EXPECT_NEAR(push.current[k], 0.0, 0.01) << push.t[k];
    }
    if (push.t[k] > 0.106 && push.t[k] < 0.2) {
      EXPECT_LT(push.current[k], -1.0) << push.t[k];
    }
  }
  // External torque schedule: sums, windows, and refuses nonsense.
  SimulatedCia402Drive drive(drive_config());
  drive.apply_external_torque(1.0, 2.0, 2.0);
  drive.apply_external_torque(1.5, -0.5);
  drive.set_external_torque_input(0.25);
  EXPECT_DOUBLE_EQ(drive.external_torque(0.5), 0.25);
  EXPECT_DOUBLE_EQ(drive.external_torque(1.2), 2.25);
  EXPECT_DOUBLE_EQ(drive.external_torque(1.7), 1.75);
  EXPECT_DOUBLE_EQ(drive.external_torque(2.5), -0.25);
  EXPECT_THROW(drive.apply_external_torque(1.0, std::nan(""), 2.0), Error);
  EXPECT_THROW(drive.apply_external_torque(2.0, 1.0, 1.0), Error);
}

// With a holding brake a disabled joint does not move under an external torque; without one
// it is pushed away.
TEST(SimulatedCia402Drive, HoldingBrakeHoldsADisabledJoint) {
  const TorqueRun braked = hold_against_external_torque(5.0, true);
  ASSERT_FALSE(braked.position.empty());
  for (double q : braked.position) EXPECT_EQ(q, 0.0);
  SimulatedCia402Drive free_drive(drive_config());
  free_drive.set_external_torque_input(5.0);
  CollectingSink sink;
  for (int k = 0; k < 100; ++k) free_drive.step(k * 1e-3, 1e-3, sink);
  EXPECT_GT(free_drive.position(), 0.01);
}

class SimulatedDrivesNoAllocation : public test::NoAllocationTest {};

template <class Master>
struct ForwardingSink : FrameSink {
  explicit ForwardingSink(Master& master) : master(master) {}
  void emit(const Frame& frame) override { master.on_frame(frame); }
  Master& master;
};

TEST_F(SimulatedDrivesNoAllocation, RunningCyclesOfMastersAndDrivesAllocateNothing) {
  test::expect_counters_work();
  const double dt = 1e-3;
  Frame out[64];

  OdriMaster odri_master;
  SimulatedOdriBoard board;
  ForwardingSink<OdriMaster> to_odri_master(odri_master);
  long k = 0;
  auto odri_cycle = [&](long cycle) {
    odri_master.update(cycle * dt);
    const int n = odri_master.poll_outgoing(out, 64);
    for (int i = 0; i < n; ++i) board.on_frame(out[i]);
    board.step(cycle * dt, dt, to_odri_master);
  };
  odri_master.start(0.0);
  while (odri_master.state() == OdriMasterState::Starting && k < 3000) odri_cycle(k++);
  ASSERT_EQ(odri_master.state(), OdriMasterState::Running) << odri_master.fault_reason();
  test::expect_no_allocation("OdriMaster + SimulatedOdriBoard running cycle", [&](int) {
    odri_master.set_current_reference(0.1, -0.1);
    odri_cycle(k++);
  });
  EXPECT_EQ(odri_master.state(), OdriMasterState::Running);

  Cia402MasterConfig config;
  config.joints = {{"j1", 1, drive_config().counts_per_radian, 0.05}};
  Cia402Master master(config);
  SimulatedCia402Drive drive(drive_config());
  ForwardingSink<Cia402Master> to_master(master);
  k = 0;
  auto cia_cycle = [&](long cycle) {
    master.update(cycle * dt);
    const int n = master.poll_outgoing(out, 64);
    for (int i = 0; i < n; ++i) drive.on_frame(out[i]);
    drive.step(cycle * dt, dt, to_master);
  };
  master.bring_up(0.0);
  while (master.state() != Cia402MasterState::Running && k < 3000) cia_cycle(k++);
  ASSERT_EQ(master.state(), Cia402MasterState::Running) << master.fault_reason();
  test::expect_no_allocation("Cia402Master + SimulatedCia402Drive running cycle", [&](int i) {
    const double target = 1e-4 * i;
    master.set_targets(&target, 1);
    cia_cycle(k++);
  });
  EXPECT_EQ(master.state(), Cia402MasterState::Running) << master.fault_reason();
}

// --- Over the virtual bus and over SLCAN on a pty ---------------------------------------------

TEST(SimulatedDrivesOverTransports, OdriAndCia402OverTheVirtualBus) {
  auto bus = std::make_shared<VirtualBus>("drives-test");
  // One endpoint per master: exchange() drains its endpoint.
  std::unique_ptr<Transport> odri_host = bus->open_endpoint("odri host");
  std::unique_ptr<Transport> canopen_host = bus->open_endpoint("canopen host");
  std::unique_ptr<Transport> device = bus->open_endpoint("drives");
  TransportSink device_sink(*device);

  OdriMaster odri_master;
  SimulatedOdriBoard board;
  Cia402MasterConfig config;
  config.joints = {{"j1", 1, drive_config().counts_per_radian, 0.05}};
  Cia402Master cia_master(config);
  SimulatedCia402Drive drive(drive_config());

  odri_master.start(0.0);
  cia_master.bring_up(0.0);
  const double dt = 1e-3;
  long k = 0;
  for (; k < 3000; ++k) {
    const double t = k * dt;
    odri_master.exchange(*odri_host, t);
    cia_master.exchange(*canopen_host, t);
    Frame frame;
    while (device->receive(frame, 0.0) == TransportStatus::Ok) {
      board.on_frame(frame);
      drive.on_frame(frame);
    }
    board.step(t, dt, device_sink);
    drive.step(t, dt, device_sink);
    if (odri_master.state() == OdriMasterState::Running &&
        cia_master.state() == Cia402MasterState::Running)
      break;
  }
  ASSERT_EQ(odri_master.state(), OdriMasterState::Running) << odri_master.fault_reason();
  ASSERT_EQ(cia_master.state(), Cia402MasterState::Running) << cia_master.fault_reason();
  // Both protocols share one bus: the ODRI ids are "not for us" to the CANopen master and back.
  EXPECT_GT(cia_master.counters().not_for_us, 0);
  EXPECT_GT(odri_master.counters().not_for_us, 0);
}

// Host-side transport wrapper that can wait (real time) until n frames have arrived, so the
// simulated-time loop stays in lockstep over a transport with real latency.
class LockstepTransport : public Transport {
 public:
  explicit LockstepTransport(Transport& inner) : inner_(inner) {}
  TransportStatus send(const Frame& frame) override { return inner_.send(frame); }
  TransportStatus receive(Frame& frame, double) override {
    if (buffer_.empty()) return TransportStatus::Timeout;
    frame = buffer_.front();
    buffer_.pop_front();
    return TransportStatus::Ok;
  }
  bool wait_for(std::size_t count, double timeout_s) {
    const auto deadline =
        std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
    while (buffer_.size() < count && std::chrono::steady_clock::now() < deadline) {
      Frame frame;
      if (inner_.receive(frame, 0.01) == TransportStatus::Ok) buffer_.push_back(frame);
    }
    return buffer_.size() >= count;
  }
  std::string name() const override { return inner_.name(); }
  const std::string& last_error() const override { return inner_.last_error(); }
  const TransportCounters& counters() const override { return inner_.counters(); }

 private:
  Transport& inner_;
  std::deque<Frame> buffer_;
};

TEST(SimulatedDrivesOverTransports, Cia402BringUpOverSlcanOnAPty) {
  auto bus = std::make_shared<VirtualBus>("slcan-drives-test");
  SlcanEmulator adapter(bus);
  std::unique_ptr<Transport> device = bus->open_endpoint("drive");
  std::unique_ptr<Transport> slcan;
  try {
    slcan = open_transport("slcan:" + adapter.slave_path());
  } catch (const Error& e) {
    GTEST_SKIP() << "SLCAN transport unavailable: " << e.what();
  }
  LockstepTransport host(*slcan);

  Cia402MasterConfig config;
  config.joints = {{"j1", 1, drive_config().counts_per_radian, 0.05}};
  Cia402Master master(config);
  SimulatedCia402Drive drive(drive_config());
  struct CountingTransportSink : FrameSink {
    explicit CountingTransportSink(Transport& t) : transport(t) {}
    void emit(const Frame& frame) override {
      transport.send(frame);
      ++count;
    }
    Transport& transport;
    std::size_t count = 0;
  } sink(*device);

  master.bring_up(0.0);
  const double dt = 1e-3;
  long host_sent = 0;
  for (long k = 0; k < 400 && master.state() != Cia402MasterState::Running; ++k) {
    const double t = k * dt;
    master.exchange(host, t);
    // Lockstep: the drive steps once every host frame of this cycle has crossed the pty.
    const long sent_now = slcan->counters().frames_sent;
    const long expected = sent_now - host_sent;
    host_sent = sent_now;
    long received = 0;
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(2);
    while (received < expected && std::chrono::steady_clock::now() < deadline) {
      Frame frame;
      if (device->receive(frame, 0.01) == TransportStatus::Ok) {
        drive.on_frame(frame);
        ++received;
      }
    }
    ASSERT_EQ(received, expected) << "host frames lost on the pty at cycle " << k;
    sink.count = 0;
    drive.step(t, dt, sink);
    ASSERT_TRUE(host.wait_for(sink.count, 2.0)) << "drive frames lost on the pty at cycle " << k;
  }
  EXPECT_EQ(master.state(), Cia402MasterState::Running) << master.fault_reason();
  EXPECT_EQ(drive.power_state(), PowerState::OperationEnabled);
  EXPECT_GT(adapter.frames_to_host(), 0);
  EXPECT_GT(adapter.frames_to_bus(), 0);
}

}  // namespace
}  // namespace trajcal::can
