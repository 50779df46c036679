// CANopen / CiA 402: codecs (exact byte layouts), the power state machine decoding, and
// Cia402Master against simulated drives in-process (simulated time only).
#include "hardware/cia402.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <memory>
#include <random>
#include <vector>

#include "hardware/simulated_drives.hpp"
#include "problems/error.hpp"

namespace trajcal::can {
namespace {

using canopen::DecodeResult;
using canopen::SdoRequest;
using canopen::SdoResponse;
using cia402::PowerState;

std::vector<std::uint8_t> bytes(const Frame& frame) {
  return std::vector<std::uint8_t>(frame.data.begin(), frame.data.begin() + frame.size);
}

TEST(CanopenCodec, NmtSyncHeartbeatLayouts) {
  const Frame start = canopen::encode_nmt(canopen::NmtCommand::Start, 5);
  EXPECT_EQ(start.id, 0x000u);
  EXPECT_EQ(bytes(start), (std::vector<std::uint8_t>{0x01, 0x05}));
  canopen::NmtCommand command;
  EXPECT_EQ(canopen::decode_nmt(start, 5, command), DecodeResult::Ok);
  EXPECT_EQ(command, canopen::NmtCommand::Start);
  EXPECT_EQ(canopen::decode_nmt(start, 6, command), DecodeResult::NotForUs);
  const Frame all = canopen::encode_nmt(canopen::NmtCommand::ResetCommunication, 0);
  EXPECT_EQ(bytes(all), (std::vector<std::uint8_t>{0x82, 0x00}));
  EXPECT_EQ(canopen::decode_nmt(all, 99, command), DecodeResult::Ok);
  EXPECT_EQ(static_cast<int>(canopen::NmtCommand::Stop), 0x02);
  EXPECT_EQ(static_cast<int>(canopen::NmtCommand::EnterPreOperational), 0x80);
  EXPECT_EQ(static_cast<int>(canopen::NmtCommand::ResetNode), 0x81);
  Frame bad = start;
  bad.size = 1;
  EXPECT_EQ(canopen::decode_nmt(bad, 5, command), DecodeResult::Malformed);

  const Frame sync = canopen::encode_sync();
  EXPECT_EQ(sync.id, 0x080u);
  EXPECT_EQ(sync.size, 0);
  EXPECT_TRUE(canopen::is_sync(sync));

  const Frame heartbeat = canopen::encode_heartbeat(7, canopen::NmtState::Operational);
  EXPECT_EQ(heartbeat.id, 0x707u);
  EXPECT_EQ(bytes(heartbeat), (std::vector<std::uint8_t>{0x05}));
  canopen::NmtState state;
  EXPECT_EQ(canopen::decode_heartbeat(heartbeat, 7, state), DecodeResult::Ok);
  EXPECT_EQ(state, canopen::NmtState::Operational);
  EXPECT_EQ(canopen::decode_heartbeat(heartbeat, 8, state), DecodeResult::NotForUs);

  const Frame emcy = canopen::encode_emergency(7, {0x8611, 0x01});
  EXPECT_EQ(emcy.id, 0x087u);
  EXPECT_EQ(bytes(emcy), (std::vector<std::uint8_t>{0x11, 0x86, 0x01, 0, 0, 0, 0, 0}));
  EXPECT_STREQ(canopen::emergency_code_text(0x8611), "following error");
  EXPECT_STREQ(canopen::emergency_code_text(0x5530), "device hardware");
  EXPECT_THROW(canopen::check_node_id(0), Error);
  EXPECT_THROW(canopen::check_node_id(128), Error);
}

TEST(CanopenCodec, ExpeditedSdoLayoutsAndRoundTrips) {
  SdoRequest write{SdoRequest::Kind::Download, 0x6060, 0, 8, 1};
  Frame frame = canopen::encode_sdo_request(3, write);
  EXPECT_EQ(frame.id, 0x603u);
  EXPECT_EQ(bytes(frame), (std::vector<std::uint8_t>{0x2F, 0x60, 0x60, 0x00, 0x08, 0, 0, 0}));
  frame = canopen::encode_sdo_request(3, {SdoRequest::Kind::Download, 0x1017, 0, 20, 2});
  EXPECT_EQ(bytes(frame), (std::vector<std::uint8_t>{0x2B, 0x17, 0x10, 0x00, 0x14, 0, 0, 0}));
  frame = canopen::encode_sdo_request(3, {SdoRequest::Kind::Download, 0x1600, 1, 0x60400010, 4});
  EXPECT_EQ(bytes(frame),
            (std::vector<std::uint8_t>{0x23, 0x00, 0x16, 0x01, 0x10, 0x00, 0x40, 0x60}));
  frame = canopen::encode_sdo_request(3, {SdoRequest::Kind::Upload, 0x6041, 0, 0, 4});
  EXPECT_EQ(bytes(frame), (std::vector<std::uint8_t>{0x40, 0x41, 0x60, 0x00, 0, 0, 0, 0}));

  SdoRequest decoded;
  frame = canopen::encode_sdo_request(3, {SdoRequest::Kind::Download, 0x6065, 0, 12345, 4});
  ASSERT_EQ(canopen::decode_sdo_request(frame, 3, decoded), DecodeResult::Ok);
  EXPECT_EQ(decoded.kind, SdoRequest::Kind::Download);
  EXPECT_EQ(decoded.index, 0x6065);
  EXPECT_EQ(decoded.value, 12345u);
  EXPECT_EQ(decoded.size, 4);
  EXPECT_EQ(canopen::decode_sdo_request(frame, 4, decoded), DecodeResult::NotForUs);
  Frame segmented = frame;
  segmented.data[0] = 0x21;  // initiate download, segmented
  EXPECT_EQ(canopen::decode_sdo_request(segmented, 3, decoded), DecodeResult::Unsupported);

  SdoResponse upload;
  upload.kind = SdoResponse::Kind::UploadData;
  upload.index = 0x6041;
  upload.value = 0x0237;
  upload.size = 2;
  frame = canopen::encode_sdo_response(3, upload);
  EXPECT_EQ(frame.id, 0x583u);
  EXPECT_EQ(bytes(frame), (std::vector<std::uint8_t>{0x4B, 0x41, 0x60, 0x00, 0x37, 0x02, 0, 0}));
  SdoResponse response;
  ASSERT_EQ(canopen::decode_sdo_response(frame, 3, response), DecodeResult::Ok);
  EXPECT_EQ(response.kind, SdoResponse::Kind::UploadData);
  EXPECT_EQ(response.value, 0x0237u);
  EXPECT_EQ(response.size, 2);

  SdoResponse abort;
  abort.kind = SdoResponse::Kind::Abort;
  abort.index = 0x2000;
  abort.abort_code = 0x06020000;
  frame = canopen::encode_sdo_response(3, abort);
  EXPECT_EQ(bytes(frame),
            (std::vector<std::uint8_t>{0x80, 0x00, 0x20, 0x00, 0x00, 0x00, 0x02, 0x06}));
  ASSERT_EQ(canopen::decode_sdo_response(frame, 3, response), DecodeResult::Ok);
  EXPECT_EQ(response.kind, SdoResponse::Kind::Abort);
  EXPECT_EQ(response.abort_code, 0x06020000u);
  EXPECT_STREQ(canopen::sdo_abort_text(response.abort_code),
               "object does not exist in the object dictionary");
  EXPECT_STREQ(canopen::sdo_abort_text(0x06090011), "sub-index does not exist");
  EXPECT_STREQ(canopen::sdo_abort_text(0x12345678), "unknown abort code");
}

TEST(Cia402Codec, StatuswordMasks) {
  struct Case {
    std::uint16_t word;
    PowerState state;
  };
  const Case cases[] = {
      {0x0000, PowerState::NotReadyToSwitchOn},
      {0x0040, PowerState::SwitchOnDisabled},
      {0x0021, PowerState::ReadyToSwitchOn},
      {0x0023, PowerState::SwitchedOn},
      {0x0027, PowerState::OperationEnabled},
      {0x0007, PowerState::QuickStopActive},
      {0x000F, PowerState::FaultReactionActive},
      {0x0008, PowerState::Fault},
      {0x0237, PowerState::OperationEnabled},
      {0x1637, PowerState::OperationEnabled},
      {0x0218, PowerState::Fault},
      {0x0250, PowerState::SwitchOnDisabled},
      {0x0231, PowerState::ReadyToSwitchOn},
      {0x0017, PowerState::QuickStopActive},
  };
  for (const Case& c : cases)
    EXPECT_EQ(cia402::decode_statusword(c.word), c.state) << std::hex << c.word;
  for (PowerState state :
       {PowerState::NotReadyToSwitchOn, PowerState::SwitchOnDisabled, PowerState::ReadyToSwitchOn,
        PowerState::SwitchedOn, PowerState::OperationEnabled, PowerState::QuickStopActive,
        PowerState::FaultReactionActive, PowerState::Fault})
    EXPECT_EQ(cia402::decode_statusword(cia402::statusword_state_bits(state)), state)
        << cia402::power_state_name(state);
  EXPECT_STREQ(cia402::power_state_name(PowerState::OperationEnabled), "Operation enabled");
}

TEST(Cia402Codec, ControlwordCommands) {
  using cia402::ControlCommand;
  EXPECT_EQ(cia402::decode_controlword(0x06), ControlCommand::Shutdown);
  EXPECT_EQ(cia402::decode_controlword(0x07), ControlCommand::SwitchOn);
  EXPECT_EQ(cia402::decode_controlword(0x0F), ControlCommand::EnableOperation);
  EXPECT_EQ(cia402::decode_controlword(0x00), ControlCommand::DisableVoltage);
  EXPECT_EQ(cia402::decode_controlword(0x0D), ControlCommand::DisableVoltage);
  EXPECT_EQ(cia402::decode_controlword(0x02), ControlCommand::QuickStop);
  EXPECT_EQ(cia402::decode_controlword(0x0B), ControlCommand::QuickStop);
  EXPECT_EQ(cia402::controlword_towards_operation(PowerState::SwitchOnDisabled), 0x06);
  EXPECT_EQ(cia402::controlword_towards_operation(PowerState::ReadyToSwitchOn), 0x07);
  EXPECT_EQ(cia402::controlword_towards_operation(PowerState::SwitchedOn), 0x0F);
}

TEST(Cia402Codec, PdoLayoutsAndCounts) {
  Frame frame = cia402::encode_rpdo1(3, {0x000F, -2});
  EXPECT_EQ(frame.id, 0x203u);
  EXPECT_EQ(bytes(frame), (std::vector<std::uint8_t>{0x0F, 0x00, 0xFE, 0xFF, 0xFF, 0xFF}));
  cia402::Rpdo1 rpdo;
  ASSERT_EQ(cia402::decode_rpdo1(frame, 3, rpdo), DecodeResult::Ok);
  EXPECT_EQ(rpdo.target_position, -2);

  frame = cia402::encode_tpdo1(3, {0x0237, 0x01020304});
  EXPECT_EQ(frame.id, 0x183u);
  EXPECT_EQ(bytes(frame), (std::vector<std::uint8_t>{0x37, 0x02, 0x04, 0x03, 0x02, 0x01}));
  cia402::Tpdo1 tpdo1;
  ASSERT_EQ(cia402::decode_tpdo1(frame, 3, tpdo1), DecodeResult::Ok);
  EXPECT_EQ(tpdo1.statusword, 0x0237);
  EXPECT_EQ(tpdo1.position_actual, 0x01020304);
  frame.size = 5;
  EXPECT_EQ(cia402::decode_tpdo1(frame, 3, tpdo1), DecodeResult::Malformed);

  frame = cia402::encode_tpdo2(3, {-1000});
  EXPECT_EQ(frame.id, 0x283u);
  EXPECT_EQ(frame.size, 4);
  cia402::Tpdo2 tpdo2;
  ASSERT_EQ(cia402::decode_tpdo2(frame, 3, tpdo2), DecodeResult::Ok);
  EXPECT_EQ(tpdo2.velocity_actual, -1000);
  EXPECT_FALSE(tpdo2.has_torque);

  // With torque feedback: velocity i32, current actual i16, torque actual i16 (per mille).
  cia402::Tpdo2 with_torque;
  with_torque.velocity_actual = 7;
  with_torque.has_torque = true;
  with_torque.current_actual = -2;
  with_torque.torque_actual = 0x0102;
  frame = cia402::encode_tpdo2(3, with_torque);
  EXPECT_EQ(frame.size, 8);
  EXPECT_EQ(bytes(frame), (std::vector<std::uint8_t>{7, 0, 0, 0, 0xFE, 0xFF, 0x02, 0x01}));
  ASSERT_EQ(cia402::decode_tpdo2(frame, 3, tpdo2), DecodeResult::Ok);
  EXPECT_TRUE(tpdo2.has_torque);
  EXPECT_EQ(tpdo2.current_actual, -2);
  EXPECT_EQ(tpdo2.torque_actual, 0x0102);
  frame.size = 6;
  EXPECT_EQ(cia402::decode_tpdo2(frame, 3, tpdo2), DecodeResult::Malformed);
  EXPECT_EQ(cia402::per_mille(1.25, 2.5), 500);
  EXPECT_EQ(cia402::per_mille(-1e9, 1.0), -32768);
  EXPECT_EQ(cia402::per_mille(std::nan(""), 1.0), 0);

  EXPECT_EQ(cia402::radians_to_counts(1.0, 1000.0), 1000);
  EXPECT_EQ(cia402::radians_to_counts(-0.0016, 1000.0), -2);
  EXPECT_EQ(cia402::radians_to_counts(1e12, 1000.0), 2147483647);
}

TEST(Cia402MasterConfig, RejectsBadConfigurations) {
  Cia402MasterConfig config;
  EXPECT_THROW(Cia402Master{config}, Error);  // no joints
  config.joints = {{"a", 1}, {"b", 1}};
  try {
    Cia402Master master(config);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("already used by joint 'a'"), std::string::npos)
        << e.what();
  }
  config.joints = {{"a", 200}};
  EXPECT_THROW(Cia402Master{config}, Error);
  config.joints = {{"a", 1}};
  config.heartbeat_timeout = 0.01;  // shorter than the heartbeat period
  EXPECT_THROW(Cia402Master{config}, Error);
}

// --- Master <-> simulated drives, in-process ---------------------------------------------------

struct CollectingSink : FrameSink {
  std::vector<Frame> frames;
  void emit(const Frame& frame) override { frames.push_back(frame); }
};

constexpr double kCountsPerRadian = 1048576.0 / (2.0 * 3.14159265358979323846);  // 2^20 / rev

struct Cia402Rig {
  explicit Cia402Rig(std::vector<double> initial, Cia402MasterConfig config = {})
      : master(with_joints(config, initial.size())) {
    for (std::size_t i = 0; i < initial.size(); ++i) {
      SimulatedCia402DriveConfig drive;
      drive.node_id = static_cast<int>(i) + 1;
      drive.counts_per_radian = kCountsPerRadian;
      drive.motor = SimulatedCia402Drive::default_motor();
      drive.initial_position = initial[i];
      drives.push_back(std::make_unique<SimulatedCia402Drive>(drive));
    }
  }
  static Cia402MasterConfig with_joints(Cia402MasterConfig config, std::size_t count) {
    if (config.joints.empty())
      for (std::size_t i = 0; i < count; ++i)
        config.joints.push_back(
            {"j" + std::to_string(i + 1), static_cast<int>(i) + 1, kCountsPerRadian, 0.05});
    return config;
  }

  void cycle() {
    const double t = time();
    master.update(t);
    Frame out[64];
    const int n = master.poll_outgoing(out, 64);
    for (int i = 0; i < n; ++i) {
      if (drop_to_drives && drop_to_drives(out[i])) continue;
      for (auto& drive : drives) drive->on_frame(out[i]);
    }
    for (auto& drive : drives) {
      sink.frames.clear();
      drive->step(t, dt, sink);
      for (const Frame& frame : sink.frames) {
        master.on_frame(frame);
        for (auto& other : drives)
          if (other != drive) other->on_frame(frame);  // one bus: everyone sees everything
      }
    }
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
  bool bring_up() {
    master.bring_up(time());
    return run_until([&] { return master.state() == Cia402MasterState::Running; }, 2.0);
  }
  double time() const { return cycles * dt; }

  Cia402Master master;
  std::vector<std::unique_ptr<SimulatedCia402Drive>> drives;
  CollectingSink sink;
  std::function<bool(const Frame&)> drop_to_drives;  // lose some host frames
  long cycles = 0;
  double dt = 1e-3;
};

// A node's power-on boot-up can reach the master after its NMT reset communication went out:
// the master takes it for the answer and starts the SDO configuration, then the node resets
// (ignoring the SDO) and boots again. The second boot-up restarts that node's configuration.
TEST(Cia402Master, LateBootUpDuringConfigurationRestartsIt) {
  Cia402Rig rig({0.3, -0.2});
  rig.master.bring_up(rig.time());
  rig.master.update(rig.time());
  Frame out[64];
  const int n = rig.master.poll_outgoing(out, 64);  // NMT reset communication, held back
  for (int node = 1; node <= 2; ++node)
    rig.master.on_frame(canopen::encode_heartbeat(node, canopen::NmtState::Initialising));
  rig.cycle();  // the master configures: its first SDO requests go out
  for (int i = 0; i < n; ++i)
    for (auto& drive : rig.drives) drive->on_frame(out[i]);  // ... and only now the reset
  ASSERT_TRUE(rig.run_until([&] { return rig.master.state() == Cia402MasterState::Running; }, 3.0))
      << rig.master.fault_reason();
}

TEST(Cia402Master, BringUpReachesOperationEnabled) {
  Cia402Rig rig({0.3, -0.2});
  ASSERT_TRUE(rig.bring_up()) << rig.master.fault_reason() << " state "
                              << cia402_master_state_name(rig.master.state());
  EXPECT_LT(rig.time(), 0.2);
  for (int i = 0; i < 2; ++i) {
    const SimulatedCia402Drive& drive = *rig.drives[i];
    EXPECT_EQ(drive.power_state(), PowerState::OperationEnabled);
    EXPECT_EQ(drive.nmt_state(), canopen::NmtState::Operational);
    EXPECT_EQ(drive.mode_of_operation(), 8);
    EXPECT_EQ(drive.heartbeat_period_ms(), 20);
    EXPECT_EQ(rig.master.joint(i).state, PowerState::OperationEnabled);
    EXPECT_EQ(rig.master.joint(i).nmt, canopen::NmtState::Operational);
  }
  EXPECT_NEAR(rig.master.joint(0).position, 0.3, 1e-3);
  EXPECT_NEAR(rig.master.joint(1).position, -0.2, 1e-3);
  EXPECT_NEAR(rig.master.target(0), 0.3, 1e-3);  // enabling holds the measured position
  for (int i = 0; i < 100; ++i) rig.cycle();
  EXPECT_EQ(rig.master.state(), Cia402MasterState::Running);
  EXPECT_NEAR(rig.drives[0]->position(), 0.3, 1e-3);  // nothing moved
  EXPECT_EQ(rig.master.counters().malformed, 0);
}

TEST(Cia402Master, CspTracksARampWithBoundedFollowingError) {
  Cia402Rig rig({0.0, 0.5});
  ASSERT_TRUE(rig.bring_up()) << rig.master.fault_reason();
  const double start = rig.time();
  const double speed = 0.5;  // [rad/s]
  double worst = 0.0, worst_measured = 0.0, peak_current = 0.0;
  for (int k = 0; k < 1000; ++k) {
    const double s = (rig.time() - start) * speed;
    const double targets[2] = {s, 0.5 - s};
    ASSERT_TRUE(rig.master.set_targets(targets, 2));
    rig.cycle();
    if (k > 50) {
      for (const auto& drive : rig.drives) {
        worst = std::max(worst, std::abs(drive->setpoint() - drive->position()));
        peak_current = std::max(peak_current, std::abs(drive->motor().current()));
      }
      // What the host sees: the target it sent one cycle earlier vs the reported position.
      worst_measured =
          std::max(worst_measured, std::abs(rig.master.joint(0).position - (s - speed * rig.dt)));
    }
  }
  ASSERT_EQ(rig.master.state(), Cia402MasterState::Running) << rig.master.fault_reason();
  EXPECT_LT(worst, 1e-3);
  EXPECT_LT(worst_measured, 2e-3);  // interpolation + feedback: about 2 cycles at 0.5 rad/s
  // A constant-velocity ramp needs only the friction current: no chatter at the limit.
  EXPECT_LT(peak_current, 0.2 * rig.drives[0]->motor().params().current_limit);
  EXPECT_NEAR(rig.drives[0]->position(), 0.5, 5e-3);
  EXPECT_NEAR(rig.drives[1]->position(), 0.0, 5e-3);
  EXPECT_NEAR(rig.master.joint(0).velocity, speed, 0.05);
}

// Bring-up maps current / torque actual into TPDO2 and reads the rated current, rated torque
// and gear ratio; a real external torque on the drive then shows as the joint torque the host
// computes (per mille x rated torque x gear ratio), opposite to the push once the loop holds.
TEST(Cia402Master, TorqueFeedbackIsMappedScaledAndFollowsAnExternalTorque) {
  Cia402Rig rig({0.0, 0.2});
  ASSERT_TRUE(rig.bring_up()) << rig.master.fault_reason();
  EXPECT_TRUE(rig.master.torque_feedback());
  for (int i = 0; i < 2; ++i) {
    const Cia402JointFeedback& fb = rig.master.joint(i);
    EXPECT_DOUBLE_EQ(fb.rated_current, 5.0);
    EXPECT_DOUBLE_EQ(fb.rated_torque, 0.25);
    EXPECT_DOUBLE_EQ(fb.gear_ratio, 100.0);
  }
  for (int i = 0; i < 20; ++i) rig.cycle();
  EXPECT_TRUE(rig.master.joint(0).has_torque);
  EXPECT_NEAR(rig.master.joint(0).joint_torque, 0.0, 0.05);
  rig.drives[0]->apply_external_torque(rig.time(), -12.0);  // N m at the joint
  for (int i = 0; i < 400; ++i) rig.cycle();
  ASSERT_EQ(rig.master.state(), Cia402MasterState::Running) << rig.master.fault_reason();
  const Cia402JointFeedback& pushed = rig.master.joint(0);
  EXPECT_NEAR(pushed.joint_torque, 12.0, 0.1);  // the motors hold against the push
  EXPECT_NEAR(pushed.current, 12.0 / (0.05 * 100.0), 0.01);
  EXPECT_NEAR(pushed.motor_torque, 0.12, 1e-3);
  EXPECT_NEAR(rig.master.joint(1).joint_torque, 0.0, 0.05);
}

TEST(Cia402Master, WithoutTorqueFeedbackTpdo2IsVelocityOnly) {
  Cia402MasterConfig config;
  config.joints = {{"j1", 1, kCountsPerRadian, 0.05}};
  config.joints[0].torque_feedback = false;
  Cia402Rig rig({0.1}, config);
  ASSERT_TRUE(rig.bring_up()) << rig.master.fault_reason();
  EXPECT_FALSE(rig.master.torque_feedback());
  for (int i = 0; i < 10; ++i) rig.cycle();
  EXPECT_FALSE(rig.master.joint(0).has_torque);
  EXPECT_GT(rig.master.joint(0).tpdo2_frames, 5);
  // The gear ratio given in the config is used without reading 0x6091.
  Cia402MasterConfig geared;
  geared.joints = {{"j1", 1, kCountsPerRadian, 0.05}};
  geared.joints[0].gear_ratio = 50.0;
  Cia402Rig rig2({0.1}, geared);
  ASSERT_TRUE(rig2.bring_up()) << rig2.master.fault_reason();
  EXPECT_DOUBLE_EQ(rig2.master.joint(0).gear_ratio, 50.0);
  geared.joints[0].gear_ratio = std::nan("");
  EXPECT_THROW(Cia402Master{geared}, Error);
}

TEST(Cia402Master, SdoAbortIsDecodedToTextInTheFaultReason) {
  Cia402Rig rig({0.0});
  rig.drop_to_drives = [](const Frame& frame) {
    return frame.id == 0x601 && frame.data[1] == 0x17 && frame.data[2] == 0x10;
  };
  rig.master.bring_up(0.0);
  ASSERT_TRUE(
      rig.run_until([&] { return rig.master.state() == Cia402MasterState::Configuring; }, 0.1));
  // The drive would accept 0x1017; answer the pending request with an abort instead.
  SdoResponse abort;
  abort.kind = SdoResponse::Kind::Abort;
  abort.index = cia402::kHeartbeatTime;
  abort.abort_code = canopen::sdo_abort::kObjectDoesNotExist;
  rig.master.on_frame(canopen::encode_sdo_response(1, abort));
  rig.cycle();
  EXPECT_EQ(rig.master.state(), Cia402MasterState::Fault);
  EXPECT_EQ(rig.master.fault(), Cia402Fault::SdoAbort);
  const std::string& reason = rig.master.fault_reason();
  EXPECT_NE(reason.find("joint 'j1' (node 1)"), std::string::npos) << reason;
  EXPECT_NE(reason.find("0x1017:0x00"), std::string::npos) << reason;
  EXPECT_NE(reason.find("0x06020000 object does not exist in the object dictionary"),
            std::string::npos)
      << reason;
}

TEST(Cia402Master, ExtraWriteToAnUnknownObjectAbortsBringUpWithText) {
  Cia402MasterConfig config;
  Cia402JointConfig joint{"wrist", 1, kCountsPerRadian, 0.05};
  joint.extra_writes.push_back({SdoRequest::Kind::Download, 0x2001, 3, 42, 2});  // vendor object
  config.joints = {joint};
  Cia402Rig rig({0.0}, config);
  rig.master.bring_up(0.0);
  ASSERT_TRUE(rig.run_until([&] { return rig.master.state() == Cia402MasterState::Fault; }, 0.5));
  EXPECT_EQ(rig.master.fault(), Cia402Fault::SdoAbort);
  EXPECT_EQ(rig.master.fault_reason(),
            "joint 'wrist' (node 1): SDO write 0x2001:0x03 aborted: 0x06020000 object does not "
            "exist in the object dictionary");
  EXPECT_EQ(rig.drives[0]->power_state(), PowerState::SwitchOnDisabled);  // nothing enabled
  EXPECT_EQ(rig.drives[0]->nmt_state(), canopen::NmtState::PreOperational);

  joint.extra_writes = {{SdoRequest::Kind::Download, 0x2001, 3, 42, 5}};
  config.joints = {joint};
  EXPECT_THROW(Cia402Master{config}, Error);
}

TEST(Cia402Master, MissingNodeAndSilentNodeFailWithReasons) {
  Cia402MasterConfig config;
  config.joints = {{"shoulder", 1, kCountsPerRadian, 0.05}, {"elbow", 9, kCountsPerRadian, 0.05}};
  Cia402Rig missing({0.0}, config);  // no drive with node 9
  missing.master.bring_up(0.0);
  ASSERT_TRUE(
      missing.run_until([&] { return missing.master.state() == Cia402MasterState::Fault; }, 2.0));
  EXPECT_EQ(missing.master.fault(), Cia402Fault::BootTimeout);
  EXPECT_NE(missing.master.fault_reason().find("joint 'elbow' (node 9): no boot-up message"),
            std::string::npos)
      << missing.master.fault_reason();

  Cia402Rig silent({0.0});
  silent.drives[0]->drop_output_from(0.0005);  // boots, then never answers an SDO
  silent.master.bring_up(0.0);
  ASSERT_TRUE(
      silent.run_until([&] { return silent.master.state() == Cia402MasterState::Fault; }, 1.0));
  EXPECT_EQ(silent.master.fault(), Cia402Fault::SdoTimeout);
  EXPECT_NE(silent.master.fault_reason().find("SDO write 0x1017:0x00 got no answer"),
            std::string::npos)
      << silent.master.fault_reason();
}

TEST(Cia402Master, DriveFaultThenFaultResetBackToOperation) {
  Cia402Rig rig({0.1, 0.2});
  ASSERT_TRUE(rig.bring_up()) << rig.master.fault_reason();
  rig.drives[1]->inject_fault_at(rig.time() + 0.05, 0x5530);
  ASSERT_TRUE(rig.run_until([&] { return rig.master.state() == Cia402MasterState::Fault; }, 0.2));
  EXPECT_EQ(rig.master.fault(), Cia402Fault::DriveFault);
  const std::string& reason = rig.master.fault_reason();
  EXPECT_NE(reason.find("joint 'j2' (node 2): drive reports Fault"), std::string::npos) << reason;
  EXPECT_NE(reason.find("EMCY 0x5530 device hardware"), std::string::npos) << reason;
  // The healthy joint is quick-stopped.
  ASSERT_TRUE(rig.run_until(
      [&] { return rig.drives[0]->power_state() == PowerState::QuickStopActive; }, 0.05));
  for (int i = 0; i < 200; ++i) rig.cycle();
  EXPECT_EQ(rig.drives[1]->power_state(), PowerState::Fault);

  rig.master.fault_reset(rig.time());
  ASSERT_TRUE(rig.run_until([&] { return rig.master.state() == Cia402MasterState::Running; }, 0.5))
      << rig.master.fault_reason();
  EXPECT_EQ(rig.drives[0]->power_state(), PowerState::OperationEnabled);
  EXPECT_EQ(rig.drives[1]->power_state(), PowerState::OperationEnabled);
  EXPECT_EQ(rig.drives[1]->error_code(), 0);
  EXPECT_EQ(rig.master.joint(1).emergency_code, 0);  // EMCY "error reset" came in
  EXPECT_NEAR(rig.drives[0]->position(), 0.1, 1e-2);
  // And it moves again.
  const double targets[2] = {0.15, 0.2};
  for (int i = 0; i < 300; ++i) {
    ASSERT_TRUE(rig.master.set_targets(targets, 2));
    rig.cycle();
  }
  EXPECT_NEAR(rig.drives[0]->position(), 0.15, 1e-3);
}

TEST(Cia402Master, FollowingErrorWindowFaultsTheDrive) {
  Cia402MasterConfig config;
  config.joints = {{"j1", 1, kCountsPerRadian, 0.002}};
  Cia402Rig rig({0.0}, config);
  ASSERT_TRUE(rig.bring_up()) << rig.master.fault_reason();
  const double jump[1] = {0.5};  // a set-point step the drive cannot follow
  ASSERT_TRUE(rig.master.set_targets(jump, 1));
  ASSERT_TRUE(rig.run_until([&] { return rig.master.state() == Cia402MasterState::Fault; }, 0.05));
  EXPECT_EQ(rig.drives[0]->error_code(), 0x8611);
  EXPECT_NE(rig.drives[0]->statusword() & cia402::kStatusFollowingError, 0);
  EXPECT_NE(rig.master.fault_reason().find("following error"), std::string::npos)
      << rig.master.fault_reason();
  ASSERT_TRUE(
      rig.run_until([&] { return rig.drives[0]->power_state() == PowerState::Fault; }, 0.5));
  EXPECT_LT(std::abs(rig.drives[0]->velocity()), 1e-2);
}

TEST(Cia402Master, QuickStopDeceleratesAndHolds) {
  Cia402Rig rig({0.0});
  ASSERT_TRUE(rig.bring_up());
  const double start = rig.time();
  for (int k = 0; k < 300; ++k) {  // 1 rad/s ramp
    const double target[1] = {rig.time() - start};
    rig.master.set_targets(target, 1);
    rig.cycle();
  }
  ASSERT_GT(rig.drives[0]->velocity(), 0.9);
  rig.master.quick_stop();
  const double stop_time = rig.time();
  ASSERT_TRUE(rig.run_until([&] { return rig.master.all_stopped(); }, 0.5));
  EXPECT_EQ(rig.drives[0]->power_state(), PowerState::QuickStopActive);
  // 1 rad/s at 20 rad/s^2: about 50 ms
  EXPECT_NEAR(rig.time() - stop_time, 0.05, 0.02);
  const double held = rig.drives[0]->position();
  for (int i = 0; i < 200; ++i) rig.cycle();
  EXPECT_NEAR(rig.drives[0]->position(), held, 1e-3);
  rig.master.disable();
  for (int i = 0; i < 3; ++i) rig.cycle();
  EXPECT_EQ(rig.drives[0]->power_state(), PowerState::SwitchOnDisabled);
  EXPECT_EQ(rig.master.state(), Cia402MasterState::Stopped);
}

TEST(Cia402Master, HeartbeatLossAndFeedbackLossAreDetected) {
  Cia402MasterConfig config;
  config.feedback_timeout = 1.0;  // let the heartbeat consumer fire first
  Cia402Rig rig({0.0, 0.0}, config);
  ASSERT_TRUE(rig.bring_up());
  const double lost = rig.time();
  rig.drives[0]->drop_output_from(lost);
  ASSERT_TRUE(rig.run_until([&] { return rig.master.state() == Cia402MasterState::Fault; }, 0.5));
  EXPECT_EQ(rig.master.fault(), Cia402Fault::HeartbeatLost);
  EXPECT_NE(rig.master.fault_reason().find("joint 'j1' (node 1): heartbeat lost"),
            std::string::npos)
      << rig.master.fault_reason();
  EXPECT_LE(rig.time() - lost, 0.1 + 2e-3);

  Cia402Rig fast({0.0});
  ASSERT_TRUE(fast.bring_up());
  fast.drives[0]->drop_output_from(fast.time());
  ASSERT_TRUE(fast.run_until([&] { return fast.master.state() == Cia402MasterState::Fault; }, 0.1));
  EXPECT_EQ(fast.master.fault(), Cia402Fault::FeedbackTimeout);
  EXPECT_NE(fast.master.fault_reason().find("no TPDO1 feedback"), std::string::npos);
}

TEST(Cia402Master, DriveLeavingOperationWithoutFaultIsDetected) {
  Cia402Rig rig({0.0, 0.0});
  ASSERT_TRUE(rig.bring_up());
  // Someone else on the bus disables joint 2 (an SDO write of controlword 0x0000).
  rig.drives[1]->on_frame(
      canopen::encode_sdo_request(2, {SdoRequest::Kind::Download, cia402::kControlword, 0, 0, 2}));
  ASSERT_TRUE(rig.run_until([&] { return rig.master.state() == Cia402MasterState::Fault; }, 0.01));
  EXPECT_EQ(rig.master.fault(), Cia402Fault::DriveLeftOperation);
  EXPECT_NE(rig.master.fault_reason().find("joint 'j2' (node 2): drive left Operation enabled "
                                           "without a fault (now 'Switch on disabled'"),
            std::string::npos)
      << rig.master.fault_reason();
  ASSERT_TRUE(rig.run_until(
      [&] { return rig.drives[0]->power_state() == PowerState::QuickStopActive; }, 0.01));
}

TEST(Cia402Master, NaNTargetIsRefused) {
  Cia402Rig rig({0.0});
  ASSERT_TRUE(rig.bring_up());
  const double bad[1] = {std::nan("")};
  EXPECT_FALSE(rig.master.set_targets(bad, 1));
  EXPECT_EQ(rig.master.fault(), Cia402Fault::InvalidTarget);
  ASSERT_TRUE(rig.run_until(
      [&] { return rig.drives[0]->power_state() == PowerState::QuickStopActive; }, 0.01));
  const double two[2] = {0.0, 0.0};
  EXPECT_FALSE(rig.master.set_targets(two, 2));
}

TEST(Cia402Master, MalformedAndUnknownFramesAreCountedNeverFatal) {
  Cia402Rig rig({0.0});
  ASSERT_TRUE(rig.bring_up());
  std::mt19937 random(3);
  std::uniform_int_distribution<int> id(0, 0x7FF), size(0, 8), byte(0, 255);
  long fed = 0;
  for (int i = 0; i < 3000; ++i) {
    Frame frame;
    frame.id = static_cast<std::uint32_t>(id(random));
    frame.size = static_cast<std::uint8_t>(size(random));
    for (auto& b : frame.data) b = static_cast<std::uint8_t>(byte(random));
    const std::uint32_t node = frame.id & 0x7F;
    if (node == 1) frame.size = static_cast<std::uint8_t>(frame.size == 6 ? 7 : frame.size);
    if (node == 1 && (frame.id & 0x780) == canopen::kTpdo2Base && frame.size == 4) frame.size = 3;
    if (node == 1 && (frame.id & 0x780) == canopen::kEmcyBase && frame.size == 8) frame.size = 2;
    if (node == 1 && (frame.id & 0x780) == canopen::kHeartbeatBase) frame.size = 0;
    if (node == 1 && (frame.id & 0x780) == canopen::kSdoResponseBase) frame.size = 3;
    rig.master.on_frame(frame);
    ++fed;
  }
  EXPECT_EQ(rig.master.counters().frames_received >= fed, true);
  EXPECT_GT(rig.master.counters().malformed, 0);
  EXPECT_GT(rig.master.counters().not_for_us, 0);
  for (int i = 0; i < 20; ++i) rig.cycle();
  EXPECT_EQ(rig.master.state(), Cia402MasterState::Running) << rig.master.fault_reason();
}

}  // namespace
}  // namespace trajcal::can
