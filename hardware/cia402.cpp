#include "hardware/cia402.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <string>

#include "problems/error.hpp"

namespace trajcal::can {

namespace {

void put_u16_le(std::uint8_t* at, std::uint16_t value) {
  at[0] = static_cast<std::uint8_t>(value);
  at[1] = static_cast<std::uint8_t>(value >> 8);
}
void put_u32_le(std::uint8_t* at, std::uint32_t value) {
  for (int i = 0; i < 4; ++i) at[i] = static_cast<std::uint8_t>(value >> (8 * i));
}
std::uint16_t get_u16_le(const std::uint8_t* at) {
  return static_cast<std::uint16_t>(at[0] | (at[1] << 8));
}
std::uint32_t get_u32_le(const std::uint8_t* at) {
  return std::uint32_t{at[0]} | (std::uint32_t{at[1]} << 8) | (std::uint32_t{at[2]} << 16) |
         (std::uint32_t{at[3]} << 24);
}

Frame classic_frame(std::uint32_t id, std::uint8_t size) {
  Frame frame;
  frame.id = id;
  frame.size = size;
  return frame;
}

bool is_plain_classic(const Frame& frame) {
  return !frame.extended && !frame.remote && !frame.fd && !frame.error;
}

std::uint32_t node_id_of(int node_id) {
  return static_cast<std::uint32_t>(node_id);
}

// Result for a frame on `id` of `node`, with exactly `size` data bytes (or at least `size` when
// `at_least`).
canopen::DecodeResult check_frame(const Frame& frame, std::uint32_t id, int size,
                                  bool at_least = false) {
  if (frame.extended || frame.id != id) return canopen::DecodeResult::NotForUs;
  if (!is_plain_classic(frame)) return canopen::DecodeResult::Malformed;
  if (at_least ? frame.size < size : frame.size != size) return canopen::DecodeResult::Malformed;
  return canopen::DecodeResult::Ok;
}

std::string hex(std::uint32_t value, int digits) {
  char text[16];
  std::snprintf(text, sizeof text, "0x%0*X", digits, static_cast<unsigned>(value));
  return text;
}

}  // namespace

namespace canopen {

void check_node_id(int node_id) {
  if (node_id < 1 || node_id > 127)
    throw Error("canopen: node id " + std::to_string(node_id) + " out of range [1, 127]");
}

const char* nmt_state_name(NmtState state) {
  switch (state) {
    case NmtState::Initialising: return "initialising";
    case NmtState::Stopped: return "stopped";
    case NmtState::Operational: return "operational";
    case NmtState::PreOperational: return "pre-operational";
  }
  return "unknown";
}

Frame encode_nmt(NmtCommand command, int node_id) {
  Frame frame = classic_frame(kNmtId, 2);
  frame.data[0] = static_cast<std::uint8_t>(command);
  frame.data[1] = static_cast<std::uint8_t>(node_id);
  return frame;
}

DecodeResult decode_nmt(const Frame& frame, int node_id, NmtCommand& command) {
  const DecodeResult result = check_frame(frame, kNmtId, 2);
  if (result != DecodeResult::Ok) return result;
  if (frame.data[1] != 0 && frame.data[1] != node_id) return DecodeResult::NotForUs;
  switch (frame.data[0]) {
    case 0x01:
    case 0x02:
    case 0x80:
    case 0x81:
    case 0x82: command = static_cast<NmtCommand>(frame.data[0]); return DecodeResult::Ok;
    default: return DecodeResult::Unsupported;
  }
}

Frame encode_sync() {
  return classic_frame(kSyncId, 0);
}

bool is_sync(const Frame& frame) {
  // CiA 301 allows an optional 1-byte counter.
  return frame.id == kSyncId && is_plain_classic(frame) && frame.size <= 1;
}

Frame encode_heartbeat(int node_id, NmtState state) {
  Frame frame = classic_frame(kHeartbeatBase + node_id_of(node_id), 1);
  frame.data[0] = static_cast<std::uint8_t>(state);
  return frame;
}

DecodeResult decode_heartbeat(const Frame& frame, int node_id, NmtState& state) {
  const DecodeResult result = check_frame(frame, kHeartbeatBase + node_id_of(node_id), 1);
  if (result != DecodeResult::Ok) return result;
  const std::uint8_t value = frame.data[0] & 0x7F;  // bit 7: node-guarding toggle
  switch (value) {
    case 0x00:
    case 0x04:
    case 0x05:
    case 0x7F: state = static_cast<NmtState>(value); return DecodeResult::Ok;
    default: return DecodeResult::Malformed;
  }
}

Frame encode_emergency(int node_id, const Emergency& emergency) {
  Frame frame = classic_frame(kEmcyBase + node_id_of(node_id), 8);
  put_u16_le(frame.data.data(), emergency.error_code);
  frame.data[2] = emergency.error_register;
  return frame;
}

DecodeResult decode_emergency(const Frame& frame, int node_id, Emergency& emergency) {
  const DecodeResult result = check_frame(frame, kEmcyBase + node_id_of(node_id), 8);
  if (result != DecodeResult::Ok) return result;
  emergency.error_code = get_u16_le(frame.data.data());
  emergency.error_register = frame.data[2];
  return DecodeResult::Ok;
}

const char* emergency_code_text(std::uint16_t code) {
  switch (code) {
    case 0x0000: return "error reset or no error";
    case 0x8110: return "CAN overrun (objects lost)";
    case 0x8120: return "CAN in error passive mode";
    case 0x8130: return "life guard error or heartbeat error";
    case 0x8140: return "recovered from bus off";
    case 0x8611: return "following error";
    case 0x2310: return "continuous over-current";
    case 0x3210: return "DC link over-voltage";
    case 0x3220: return "DC link under-voltage";
    case 0x4310: return "excess temperature drive";
    case 0x7305: return "incremental sensor 1 fault";
    default: break;
  }
  switch (code & 0xF000) {
    case 0x1000: return "generic error";
    case 0x2000: return "current";
    case 0x3000: return "voltage";
    case 0x4000: return "temperature";
    case 0x5000: return "device hardware";
    case 0x6000: return "device software";
    case 0x7000: return "additional modules";
    case 0x8000: return "monitoring";
    case 0x9000: return "external error";
    case 0xF000: return "additional functions / device specific";
    default: return "unknown error code";
  }
}

Frame encode_sdo_request(int node_id, const SdoRequest& request) {
  Frame frame = classic_frame(kSdoRequestBase + node_id_of(node_id), 8);
  if (request.kind == SdoRequest::Kind::Download) {
    const int size = std::clamp<int>(request.size, 1, 4);
    // ccs 1, expedited, size indicated, n = 4 - size unused bytes
    frame.data[0] = static_cast<std::uint8_t>(0x23 | ((4 - size) << 2));
    put_u32_le(frame.data.data() + 4, request.value);
    for (int i = 4 + size; i < 8; ++i) frame.data[i] = 0;
  } else {
    frame.data[0] = 0x40;
  }
  put_u16_le(frame.data.data() + 1, request.index);
  frame.data[3] = request.subindex;
  return frame;
}

DecodeResult decode_sdo_request(const Frame& frame, int node_id, SdoRequest& request) {
  const DecodeResult result = check_frame(frame, kSdoRequestBase + node_id_of(node_id), 8);
  if (result != DecodeResult::Ok) return result;
  const std::uint8_t command = frame.data[0];
  request.index = get_u16_le(frame.data.data() + 1);
  request.subindex = frame.data[3];
  const int ccs = command >> 5;
  if (ccs == 2) {
    request.kind = SdoRequest::Kind::Upload;
    return DecodeResult::Ok;
  }
  if (ccs == 1 && (command & 0x02)) {  // expedited download
    request.kind = SdoRequest::Kind::Download;
    request.size = (command & 0x01) ? static_cast<std::uint8_t>(4 - ((command >> 2) & 0x3)) : 4;
    std::uint32_t value = get_u32_le(frame.data.data() + 4);
    if (request.size < 4) value &= (1u << (8 * request.size)) - 1u;
    request.value = value;
    return DecodeResult::Ok;
  }
  return DecodeResult::Unsupported;  // segmented / block transfers, abort from the client
}

Frame encode_sdo_response(int node_id, const SdoResponse& response) {
  Frame frame = classic_frame(kSdoResponseBase + node_id_of(node_id), 8);
  switch (response.kind) {
    case SdoResponse::Kind::DownloadAck: frame.data[0] = 0x60; break;
    case SdoResponse::Kind::UploadData: {
      const int size = std::clamp<int>(response.size, 1, 4);
      frame.data[0] = static_cast<std::uint8_t>(0x43 | ((4 - size) << 2));
      put_u32_le(frame.data.data() + 4, response.value);
      for (int i = 4 + size; i < 8; ++i) frame.data[i] = 0;
      break;
    }
    case SdoResponse::Kind::Abort:
      frame.data[0] = 0x80;
      put_u32_le(frame.data.data() + 4, response.abort_code);
      break;
  }
  put_u16_le(frame.data.data() + 1, response.index);
  frame.data[3] = response.subindex;
  return frame;
}

DecodeResult decode_sdo_response(const Frame& frame, int node_id, SdoResponse& response) {
  const DecodeResult result = check_frame(frame, kSdoResponseBase + node_id_of(node_id), 8);
  if (result != DecodeResult::Ok) return result;
  const std::uint8_t command = frame.data[0];
  response.index = get_u16_le(frame.data.data() + 1);
  response.subindex = frame.data[3];
  if (command == 0x80) {
    response.kind = SdoResponse::Kind::Abort;
    response.abort_code = get_u32_le(frame.data.data() + 4);
    return DecodeResult::Ok;
  }
  if (command == 0x60) {
    response.kind = SdoResponse::Kind::DownloadAck;
    return DecodeResult::Ok;
  }
  if ((command >> 5) == 2 && (command & 0x02)) {  // expedited upload response
    response.kind = SdoResponse::Kind::UploadData;
    response.size = (command & 0x01) ? static_cast<std::uint8_t>(4 - ((command >> 2) & 0x3)) : 4;
    std::uint32_t value = get_u32_le(frame.data.data() + 4);
    if (response.size < 4) value &= (1u << (8 * response.size)) - 1u;
    response.value = value;
    return DecodeResult::Ok;
  }
  return DecodeResult::Unsupported;
}

const char* sdo_abort_text(std::uint32_t code) {
  switch (code) {
    case 0x05030000: return "toggle bit not alternated";
    case 0x05040000: return "SDO protocol timed out";
    case 0x05040001: return "client/server command specifier not valid or unknown";
    case 0x05040002: return "invalid block size";
    case 0x05040003: return "invalid sequence number";
    case 0x05040004: return "CRC error";
    case 0x05040005: return "out of memory";
    case 0x06010000: return "unsupported access to an object";
    case 0x06010001: return "attempt to read a write only object";
    case 0x06010002: return "attempt to write a read only object";
    case 0x06020000: return "object does not exist in the object dictionary";
    case 0x06040041: return "object cannot be mapped to the PDO";
    case 0x06040042:
      return "the number and length of the objects to be mapped would exceed PDO length";
    case 0x06040043: return "general parameter incompatibility";
    case 0x06040047: return "general internal incompatibility in the device";
    case 0x06060000: return "access failed due to a hardware error";
    case 0x06070010: return "data type does not match, length of service parameter does not match";
    case 0x06070012: return "data type does not match, length of service parameter too high";
    case 0x06070013: return "data type does not match, length of service parameter too low";
    case 0x06090011: return "sub-index does not exist";
    case 0x06090030: return "invalid value for parameter";
    case 0x06090031: return "value of parameter written too high";
    case 0x06090032: return "value of parameter written too low";
    case 0x06090036: return "maximum value is less than minimum value";
    case 0x060A0023: return "resource not available: SDO connection";
    case 0x08000000: return "general error";
    case 0x08000020: return "data cannot be transferred or stored to the application";
    case 0x08000021:
      return "data cannot be transferred or stored to the application because of local control";
    case 0x08000022:
      return "data cannot be transferred or stored to the application because of the present "
             "device state";
    case 0x08000023: return "object dictionary dynamic generation fails or no object dictionary";
    case 0x08000024: return "no data available";
    default: return "unknown abort code";
  }
}

}  // namespace canopen

namespace cia402 {

const char* power_state_name(PowerState state) {
  switch (state) {
    case PowerState::NotReadyToSwitchOn: return "Not ready to switch on";
    case PowerState::SwitchOnDisabled: return "Switch on disabled";
    case PowerState::ReadyToSwitchOn: return "Ready to switch on";
    case PowerState::SwitchedOn: return "Switched on";
    case PowerState::OperationEnabled: return "Operation enabled";
    case PowerState::QuickStopActive: return "Quick stop active";
    case PowerState::FaultReactionActive: return "Fault reaction active";
    case PowerState::Fault: return "Fault";
  }
  return "unknown";
}

PowerState decode_statusword(std::uint16_t word) {
  switch (word & 0x4F) {
    case 0x00: return PowerState::NotReadyToSwitchOn;
    case 0x40: return PowerState::SwitchOnDisabled;
    case 0x0F: return PowerState::FaultReactionActive;
    case 0x08: return PowerState::Fault;
    default: break;
  }
  switch (word & 0x6F) {
    case 0x21: return PowerState::ReadyToSwitchOn;
    case 0x23: return PowerState::SwitchedOn;
    case 0x27: return PowerState::OperationEnabled;
    case 0x07: return PowerState::QuickStopActive;
    default: return PowerState::NotReadyToSwitchOn;
  }
}

std::uint16_t statusword_state_bits(PowerState state) {
  switch (state) {
    case PowerState::NotReadyToSwitchOn: return 0x0000;
    case PowerState::SwitchOnDisabled: return 0x0040;
    case PowerState::ReadyToSwitchOn: return 0x0031;
    case PowerState::SwitchedOn: return 0x0033;
    case PowerState::OperationEnabled: return 0x0037;
    case PowerState::QuickStopActive: return 0x0017;
    case PowerState::FaultReactionActive: return 0x001F;
    case PowerState::Fault: return 0x0018;
  }
  return 0x0000;
}

ControlCommand decode_controlword(std::uint16_t word) {
  if ((word & 0x02) == 0) return ControlCommand::DisableVoltage;
  if ((word & 0x06) == 0x02) return ControlCommand::QuickStop;
  if ((word & 0x07) == 0x06) return ControlCommand::Shutdown;
  if ((word & 0x0F) == 0x07) return ControlCommand::SwitchOn;
  return ControlCommand::EnableOperation;  // xxxx 1111
}

std::uint16_t controlword_towards_operation(PowerState state) {
  switch (state) {
    case PowerState::SwitchOnDisabled: return controlword::kShutdown;
    case PowerState::ReadyToSwitchOn: return controlword::kSwitchOn;
    case PowerState::SwitchedOn:
    case PowerState::OperationEnabled: return controlword::kEnableOperation;
    default: return controlword::kDisableVoltage;
  }
}

Frame encode_rpdo1(int node_id, const Rpdo1& pdo) {
  Frame frame = classic_frame(canopen::kRpdo1Base + node_id_of(node_id), 6);
  put_u16_le(frame.data.data(), pdo.controlword);
  put_u32_le(frame.data.data() + 2, static_cast<std::uint32_t>(pdo.target_position));
  return frame;
}

canopen::DecodeResult decode_rpdo1(const Frame& frame, int node_id, Rpdo1& pdo) {
  const auto result = check_frame(frame, canopen::kRpdo1Base + node_id_of(node_id), 6);
  if (result != canopen::DecodeResult::Ok) return result;
  pdo.controlword = get_u16_le(frame.data.data());
  pdo.target_position = static_cast<std::int32_t>(get_u32_le(frame.data.data() + 2));
  return result;
}

Frame encode_tpdo1(int node_id, const Tpdo1& pdo) {
  Frame frame = classic_frame(canopen::kTpdo1Base + node_id_of(node_id), 6);
  put_u16_le(frame.data.data(), pdo.statusword);
  put_u32_le(frame.data.data() + 2, static_cast<std::uint32_t>(pdo.position_actual));
  return frame;
}

canopen::DecodeResult decode_tpdo1(const Frame& frame, int node_id, Tpdo1& pdo) {
  const auto result = check_frame(frame, canopen::kTpdo1Base + node_id_of(node_id), 6);
  if (result != canopen::DecodeResult::Ok) return result;
  pdo.statusword = get_u16_le(frame.data.data());
  pdo.position_actual = static_cast<std::int32_t>(get_u32_le(frame.data.data() + 2));
  return result;
}

Frame encode_tpdo2(int node_id, const Tpdo2& pdo) {
  Frame frame = classic_frame(canopen::kTpdo2Base + node_id_of(node_id), pdo.has_torque ? 8 : 4);
  put_u32_le(frame.data.data(), static_cast<std::uint32_t>(pdo.velocity_actual));
  if (pdo.has_torque) {
    put_u16_le(frame.data.data() + 4, static_cast<std::uint16_t>(pdo.current_actual));
    put_u16_le(frame.data.data() + 6, static_cast<std::uint16_t>(pdo.torque_actual));
  }
  return frame;
}

canopen::DecodeResult decode_tpdo2(const Frame& frame, int node_id, Tpdo2& pdo) {
  const int size = frame.size == 8 ? 8 : 4;
  const auto result = check_frame(frame, canopen::kTpdo2Base + node_id_of(node_id), size);
  if (result != canopen::DecodeResult::Ok) return result;
  pdo.velocity_actual = static_cast<std::int32_t>(get_u32_le(frame.data.data()));
  pdo.has_torque = size == 8;
  pdo.current_actual =
      pdo.has_torque ? static_cast<std::int16_t>(get_u16_le(frame.data.data() + 4)) : 0;
  pdo.torque_actual =
      pdo.has_torque ? static_cast<std::int16_t>(get_u16_le(frame.data.data() + 6)) : 0;
  return result;
}

std::int16_t per_mille(double value, double rated) {
  const double v = std::round(1000.0 * value / rated);
  if (std::isnan(v)) return 0;
  return static_cast<std::int16_t>(std::clamp(v, -32768.0, 32767.0));
}

std::int32_t radians_to_counts(double radians, double counts_per_radian) {
  constexpr double lo = static_cast<double>(std::numeric_limits<std::int32_t>::min());
  constexpr double hi = static_cast<double>(std::numeric_limits<std::int32_t>::max());
  const double counts = std::round(radians * counts_per_radian);
  if (std::isnan(counts)) return 0;
  return static_cast<std::int32_t>(std::clamp(counts, lo, hi));
}

}  // namespace cia402

// --- Cia402Master ----------------------------------------------------------------------------

void Cia402MasterConfig::validate() const {
  auto fail = [](const std::string& what) { throw Error("cia402 master config: " + what); };
  if (joints.empty()) fail("no joints");
  for (std::size_t i = 0; i < joints.size(); ++i) {
    const Cia402JointConfig& joint = joints[i];
    const std::string name = "joint " + std::to_string(i) + " '" + joint.name + "'";
    if (joint.node_id < 1 || joint.node_id > 127)
      fail(name + ": node id " + std::to_string(joint.node_id) + " out of range [1, 127]");
    if (!std::isfinite(joint.gear_ratio))
      fail(name + ": gear_ratio must be finite (<= 0: read 0x6091 from the drive)");
    for (std::size_t k = 0; k < i; ++k)
      if (joints[k].node_id == joint.node_id)
        fail(name + ": node id " + std::to_string(joint.node_id) + " already used by joint '" +
             joints[k].name + "'");
    if (!(std::isfinite(joint.counts_per_radian) && joint.counts_per_radian > 0))
      fail(name + ": counts_per_radian must be positive");
    if (!std::isfinite(joint.following_error_window))
      fail(name + ": following_error_window must be finite");
    for (const canopen::SdoRequest& extra : joint.extra_writes)
      if (extra.size < 1 || extra.size > 4)
        fail(name + ": extra write " + hex(extra.index, 4) + ":" + hex(extra.subindex, 2) +
             " has size " + std::to_string(extra.size) + " (expedited SDO: 1..4 bytes)");
  }
  auto positive = [&](double value, const char* field) {
    if (!(std::isfinite(value) && value > 0))
      fail(std::string(field) + " must be positive (got " + std::to_string(value) + ")");
  };
  positive(boot_timeout, "boot_timeout");
  positive(sdo_timeout, "sdo_timeout");
  positive(nmt_start_timeout, "nmt_start_timeout");
  positive(enable_timeout, "enable_timeout");
  positive(heartbeat_timeout, "heartbeat_timeout");
  positive(feedback_timeout, "feedback_timeout");
  if (heartbeat_period_ms < 1 || heartbeat_period_ms > 65535)
    fail("heartbeat_period_ms must be in [1, 65535] (got " + std::to_string(heartbeat_period_ms) +
         ")");
  if (heartbeat_timeout <= 1e-3 * heartbeat_period_ms)
    fail("heartbeat_timeout must exceed the heartbeat period");
}

const char* cia402_master_state_name(Cia402MasterState state) {
  switch (state) {
    case Cia402MasterState::Idle: return "idle";
    case Cia402MasterState::Booting: return "booting";
    case Cia402MasterState::Configuring: return "configuring";
    case Cia402MasterState::Starting: return "starting";
    case Cia402MasterState::Enabling: return "enabling";
    case Cia402MasterState::Running: return "running";
    case Cia402MasterState::QuickStop: return "quick stop";
    case Cia402MasterState::Stopped: return "stopped";
    case Cia402MasterState::Fault: return "fault";
  }
  return "unknown";
}

const char* cia402_fault_name(Cia402Fault fault) {
  switch (fault) {
    case Cia402Fault::None: return "none";
    case Cia402Fault::BootTimeout: return "boot timeout";
    case Cia402Fault::SdoTimeout: return "SDO timeout";
    case Cia402Fault::SdoAbort: return "SDO abort";
    case Cia402Fault::UnexpectedValue: return "unexpected value";
    case Cia402Fault::NmtStartTimeout: return "NMT start timeout";
    case Cia402Fault::EnableTimeout: return "enable timeout";
    case Cia402Fault::DriveFault: return "drive fault";
    case Cia402Fault::DriveLeftOperation: return "drive left operation";
    case Cia402Fault::HeartbeatLost: return "heartbeat lost";
    case Cia402Fault::NmtStateLost: return "NMT state lost";
    case Cia402Fault::FeedbackTimeout: return "feedback timeout";
    case Cia402Fault::InvalidTarget: return "invalid target";
  }
  return "unknown";
}

Cia402Master::Cia402Master(Cia402MasterConfig config) : config_(std::move(config)) {
  config_.validate();
  joints_.resize(config_.joints.size());
  for (std::size_t i = 0; i < joints_.size(); ++i) {
    Joint& joint = joints_[i];
    joint.config = config_.joints[i];
    using Kind = canopen::SdoRequest::Kind;
    auto write = [&](std::uint16_t index, std::uint8_t sub, std::uint32_t value,
                     std::uint8_t size) {
      SdoStep step;
      step.request = {Kind::Download, index, sub, value, size};
      joint.program.push_back(step);
    };
    auto read = [&](std::uint16_t index, SdoStep::Check check, std::uint32_t expected,
                    std::uint8_t sub = 0) {
      SdoStep step;
      step.request = {Kind::Upload, index, sub, 0, 4};
      step.check = check;
      step.expected = expected;
      joint.program.push_back(step);
    };
    write(cia402::kHeartbeatTime, 0, static_cast<std::uint32_t>(config_.heartbeat_period_ms), 2);
    auto map = [&](std::uint16_t index, const std::uint32_t* entries, int count) {
      write(index, 0, 0, 1);
      for (int k = 0; k < count; ++k) write(index, static_cast<std::uint8_t>(k + 1), entries[k], 4);
      write(index, 0, static_cast<std::uint32_t>(count), 1);
    };
    map(cia402::kRpdo1Mapping, cia402::kRpdo1Entries.data(), 2);
    map(cia402::kTpdo1Mapping, cia402::kTpdo1Entries.data(), 2);
    map(cia402::kTpdo2Mapping, cia402::kTpdo2Entries.data(),
        joint.config.torque_feedback ? static_cast<int>(cia402::kTpdo2Entries.size())
                                     : cia402::kTpdo2VelocityOnlyEntries);
    const double window = joint.config.following_error_window;
    const std::uint32_t window_counts =
        window <= 0 ? cia402::kFollowingErrorWindowOff
                    : static_cast<std::uint32_t>(std::min(
                          std::round(window * joint.config.counts_per_radian), 4294967294.0));
    write(cia402::kFollowingErrorWindow, 0, window_counts, 4);
    for (canopen::SdoRequest extra : joint.config.extra_writes) {
      extra.kind = Kind::Download;
      write(extra.index, extra.subindex, extra.value, extra.size);
    }
    write(cia402::kModesOfOperation, 0,
          static_cast<std::uint32_t>(cia402::kModeCyclicSynchronousPosition), 1);
    read(cia402::kModesOfOperationDisplay, SdoStep::Check::Equals,
         static_cast<std::uint32_t>(cia402::kModeCyclicSynchronousPosition));
    read(cia402::kPositionActual, SdoStep::Check::StorePosition, 0);
    if (joint.config.torque_feedback) {
      read(cia402::kMotorRatedCurrent, SdoStep::Check::StoreRatedCurrent, 0);
      read(cia402::kMotorRatedTorque, SdoStep::Check::StoreRatedTorque, 0);
      if (joint.config.gear_ratio > 0) {
        joint.feedback.gear_ratio = joint.config.gear_ratio;
      } else {
        read(cia402::kGearRatio, SdoStep::Check::StoreGearMotor, 0, 1);
        read(cia402::kGearRatio, SdoStep::Check::StoreGearShaft, 0, 2);
      }
    }
  }
  // Per cycle: one RPDO per joint and a SYNC, plus one SDO / NMT per joint and some slack.
  outgoing_.resize(3 * joints_.size() + 8);
  fault_reason_.reserve(256);
}

std::string Cia402Master::where(const Joint& joint) const {
  return "joint '" + joint.config.name + "' (node " + std::to_string(joint.config.node_id) + ")";
}

void Cia402Master::queue(const Frame& frame) {
  const int capacity = static_cast<int>(outgoing_.size());
  if (outgoing_count_ == capacity) {
    ++counters_.outgoing_overflows;
    outgoing_head_ = (outgoing_head_ + 1) % capacity;
    --outgoing_count_;
  }
  outgoing_[(outgoing_head_ + outgoing_count_) % capacity] = frame;
  ++outgoing_count_;
}

int Cia402Master::poll_outgoing(Frame* out, int max_frames) {
  const int capacity = static_cast<int>(outgoing_.size());
  int n = 0;
  while (n < max_frames && outgoing_count_ > 0) {
    out[n++] = outgoing_[outgoing_head_];
    outgoing_head_ = (outgoing_head_ + 1) % capacity;
    --outgoing_count_;
  }
  return n;
}

void Cia402Master::exchange(Transport& transport, double t) {
  Frame frame;
  while (transport.receive(frame, 0.0) == TransportStatus::Ok) on_frame(frame);
  update(t);
  const int capacity = static_cast<int>(outgoing_.size());
  while (outgoing_count_ > 0) {
    if (transport.send(outgoing_[outgoing_head_]) != TransportStatus::Ok) break;
    outgoing_head_ = (outgoing_head_ + 1) % capacity;
    --outgoing_count_;
  }
}

void Cia402Master::enter_state(Cia402MasterState state, double t) {
  state_ = state;
  state_since_ = t;
}

void Cia402Master::enter_fault(Cia402Fault fault, const std::string& reason) {
  if (state_ == Cia402MasterState::Fault) return;
  fault_ = fault;
  fault_reason_ = reason;
  state_ = Cia402MasterState::Fault;
  hold_measured_positions();
}

void Cia402Master::hold_measured_positions() {
  for (Joint& joint : joints_) joint.target = joint.feedback.position;
}

void Cia402Master::bring_up(double t) {
  fault_ = Cia402Fault::None;
  fault_reason_.clear();
  outgoing_count_ = 0;
  for (Joint& joint : joints_) {
    joint.feedback.booted = false;
    joint.step = 0;
    joint.request_pending = false;
    joint.reset_phase = 0;
    queue(canopen::encode_nmt(canopen::NmtCommand::ResetCommunication, joint.config.node_id));
  }
  enter_state(Cia402MasterState::Booting, t);
}

bool Cia402Master::set_targets(const double* positions, int count) {
  if (count != joint_count()) {
    enter_fault(Cia402Fault::InvalidTarget, "cia402 master: " + std::to_string(count) +
                                                " targets for " + std::to_string(joint_count()) +
                                                " joints");
    return false;
  }
  for (int i = 0; i < count; ++i) {
    if (!std::isfinite(positions[i])) {
      enter_fault(Cia402Fault::InvalidTarget, where(joints_[i]) + ": target is not finite");
      return false;
    }
  }
  if (state_ != Cia402MasterState::Running) return false;
  for (int i = 0; i < count; ++i) joints_[i].target = positions[i];
  return true;
}

void Cia402Master::quick_stop() {
  if (state_ == Cia402MasterState::Idle || state_ == Cia402MasterState::Booting ||
      state_ == Cia402MasterState::Configuring || state_ == Cia402MasterState::Starting)
    return;
  if (state_ != Cia402MasterState::Fault) state_ = Cia402MasterState::QuickStop;
  hold_measured_positions();
}

void Cia402Master::disable() {
  if (state_ != Cia402MasterState::Fault) state_ = Cia402MasterState::Stopped;
}

void Cia402Master::fault_reset(double t) {
  if (state_ != Cia402MasterState::Fault && state_ != Cia402MasterState::QuickStop &&
      state_ != Cia402MasterState::Stopped)
    return;
  fault_ = Cia402Fault::None;
  fault_reason_.clear();
  for (Joint& joint : joints_) {
    joint.reset_phase = joint.feedback.state == cia402::PowerState::Fault ? 1 : 0;
    joint.last_heartbeat = joint.last_tpdo1 = t;
  }
  hold_measured_positions();
  enter_state(Cia402MasterState::Enabling, t);
}

bool Cia402Master::torque_feedback() const {
  for (const Joint& joint : joints_)
    if (!joint.config.torque_feedback || !(joint.feedback.rated_torque > 0) ||
        !(joint.feedback.gear_ratio > 0))
      return false;
  return !joints_.empty();
}

bool Cia402Master::all_stopped(double speed) const {
  for (const Joint& joint : joints_)
    if (joint.feedback.state != cia402::PowerState::QuickStopActive ||
        std::abs(joint.feedback.velocity) > speed)
      return false;
  return true;
}

void Cia402Master::on_frame(const Frame& frame) {
  ++counters_.frames_received;
  if (frame.extended || frame.error) {
    ++counters_.not_for_us;
    return;
  }
  const std::uint32_t function = frame.id & 0x780;
  const int node = static_cast<int>(frame.id & 0x7F);
  Joint* joint = nullptr;
  for (Joint& candidate : joints_)
    if (candidate.config.node_id == node) joint = &candidate;
  if (joint == nullptr || node == 0) {
    ++counters_.not_for_us;
    return;
  }
  canopen::DecodeResult result = canopen::DecodeResult::NotForUs;
  Cia402JointFeedback& feedback = joint->feedback;
  const double cpr = joint->config.counts_per_radian;
  switch (function) {
    case canopen::kTpdo1Base: {
      cia402::Tpdo1 pdo;
      result = cia402::decode_tpdo1(frame, node, pdo);
      if (result != canopen::DecodeResult::Ok) break;
      feedback.statusword = pdo.statusword;
      feedback.state = cia402::decode_statusword(pdo.statusword);
      feedback.position = pdo.position_actual / cpr;
      ++feedback.tpdo1_frames;
      joint->tpdo1_since_update = true;
      break;
    }
    case canopen::kTpdo2Base: {
      cia402::Tpdo2 pdo;
      result = cia402::decode_tpdo2(frame, node, pdo);
      if (result != canopen::DecodeResult::Ok) break;
      feedback.velocity = pdo.velocity_actual / cpr;
      ++feedback.tpdo2_frames;
      if (pdo.has_torque && joint->config.torque_feedback && feedback.rated_torque > 0 &&
          feedback.rated_current > 0 && feedback.gear_ratio > 0) {
        // Per mille of the rated values -> SI, motor side; joint side through the gearbox.
        feedback.current = 1e-3 * pdo.current_actual * feedback.rated_current;
        feedback.motor_torque = 1e-3 * pdo.torque_actual * feedback.rated_torque;
        feedback.joint_torque = feedback.motor_torque * feedback.gear_ratio;
        feedback.has_torque = true;
      }
      break;
    }
    case canopen::kHeartbeatBase: {
      canopen::NmtState nmt;
      result = canopen::decode_heartbeat(frame, node, nmt);
      if (result != canopen::DecodeResult::Ok) break;
      if (nmt == canopen::NmtState::Initialising) {
        feedback.booted = true;
        nmt = canopen::NmtState::PreOperational;  // boot-up: the node enters pre-operational
        // A boot-up while we configure the node: it has (re)booted — e.g. its power-on boot-up
        // overtook our reset communication, which then reset it again — and dropped what it
        // was told, so configure it from the start.
        if (state_ == Cia402MasterState::Configuring) {
          joint->step = 0;
          joint->request_pending = false;
        }
      }
      feedback.nmt = nmt;
      ++feedback.heartbeats;
      joint->heartbeat_since_update = true;
      break;
    }
    case canopen::kEmcyBase: {
      canopen::Emergency emergency;
      result = canopen::decode_emergency(frame, node, emergency);
      if (result == canopen::DecodeResult::Ok) feedback.emergency_code = emergency.error_code;
      break;
    }
    case canopen::kSdoResponseBase: {
      canopen::SdoResponse response;
      result = canopen::decode_sdo_response(frame, node, response);
      if (result != canopen::DecodeResult::Ok) break;
      if (!joint->request_pending || joint->step >= static_cast<int>(joint->program.size())) {
        ++counters_.unexpected_sdo;
        break;
      }
      const SdoStep& step = joint->program[joint->step];
      if (response.index != step.request.index || response.subindex != step.request.subindex) {
        ++counters_.unexpected_sdo;
        break;
      }
      joint->request_pending = false;
      const bool upload = step.request.kind == canopen::SdoRequest::Kind::Upload;
      const char* verb = upload ? "read" : "write";
      const std::string object = hex(step.request.index, 4) + ":" + hex(step.request.subindex, 2);
      if (response.kind == canopen::SdoResponse::Kind::Abort) {
        enter_fault(Cia402Fault::SdoAbort, where(*joint) + ": SDO " + verb + " " + object +
                                               " aborted: " + hex(response.abort_code, 8) + " " +
                                               canopen::sdo_abort_text(response.abort_code));
        break;
      }
      const bool kind_ok = upload == (response.kind == canopen::SdoResponse::Kind::UploadData);
      if (!kind_ok) {
        ++counters_.unexpected_sdo;
        joint->request_pending = true;
        break;
      }
      if (step.check == SdoStep::Check::Equals && response.value != step.expected) {
        enter_fault(Cia402Fault::UnexpectedValue,
                    where(*joint) + ": SDO read " + object + " returned " +
                        std::to_string(response.value) + ", expected " +
                        std::to_string(step.expected));
        break;
      }
      if (step.check == SdoStep::Check::StorePosition) {
        feedback.position = static_cast<std::int32_t>(response.value) / cpr;
        joint->target = feedback.position;
      }
      const bool scale = step.check == SdoStep::Check::StoreRatedCurrent ||
                         step.check == SdoStep::Check::StoreRatedTorque ||
                         step.check == SdoStep::Check::StoreGearMotor ||
                         step.check == SdoStep::Check::StoreGearShaft;
      if (scale && response.value == 0) {
        enter_fault(Cia402Fault::UnexpectedValue,
                    where(*joint) + ": SDO read " + object +
                        " returned 0 (torque feedback needs the rated current 0x6075, rated "
                        "torque 0x6076 and gear ratio 0x6091 to be non-zero)");
        break;
      }
      switch (step.check) {
        case SdoStep::Check::StoreRatedCurrent:
          feedback.rated_current = 1e-3 * response.value;  // mA -> A
          break;
        case SdoStep::Check::StoreRatedTorque:
          feedback.rated_torque = 1e-3 * response.value;  // mN m -> N m
          break;
        case SdoStep::Check::StoreGearMotor: joint->gear_motor_revs = response.value; break;
        case SdoStep::Check::StoreGearShaft:
          feedback.gear_ratio = joint->gear_motor_revs / response.value;
          break;
        default: break;
      }
      ++joint->step;
      break;
    }
    default: result = canopen::DecodeResult::NotForUs; break;
  }
  if (result == canopen::DecodeResult::NotForUs) ++counters_.not_for_us;
  if (result == canopen::DecodeResult::Malformed || result == canopen::DecodeResult::Unsupported)
    ++counters_.malformed;
}

void Cia402Master::send_cyclic(double) {
  using cia402::PowerState;
  for (Joint& joint : joints_) {
    std::uint16_t word = cia402::controlword::kEnableOperation;
    const PowerState drive = joint.feedback.state;
    switch (state_) {
      case Cia402MasterState::Enabling:
        if (drive == PowerState::Fault && joint.reset_phase == 1) {
          word = cia402::controlword::kDisableVoltage;  // bit 7 low first, for a clean edge
          joint.reset_phase = 2;
        } else if (drive == PowerState::Fault && joint.reset_phase == 2) {
          word = cia402::controlword::kFaultReset;
        } else {
          if (drive != PowerState::Fault) joint.reset_phase = 0;
          word = cia402::controlword_towards_operation(drive);
          joint.target = joint.feedback.position;  // enabling holds where it stands
        }
        break;
      case Cia402MasterState::Running: word = cia402::controlword::kEnableOperation; break;
      case Cia402MasterState::QuickStop:
      case Cia402MasterState::Fault:
        word = drive == PowerState::OperationEnabled || drive == PowerState::QuickStopActive
                   ? cia402::controlword::kQuickStop
                   : cia402::controlword::kDisableVoltage;
        break;
      default: word = cia402::controlword::kDisableVoltage; break;
    }
    joint.controlword = word;
    queue(cia402::encode_rpdo1(
        joint.config.node_id,
        {word, cia402::radians_to_counts(joint.target, joint.config.counts_per_radian)}));
  }
  queue(canopen::encode_sync());
  ++counters_.sync_sent;
}

void Cia402Master::update(double t) {
  using cia402::PowerState;
  for (Joint& joint : joints_) {
    if (joint.heartbeat_since_update) joint.last_heartbeat = t;
    if (joint.tpdo1_since_update) joint.last_tpdo1 = t;
    joint.heartbeat_since_update = joint.tpdo1_since_update = false;
  }
  const double elapsed = t - state_since_;
  switch (state_) {
    case Cia402MasterState::Idle: return;
    case Cia402MasterState::Booting: {
      bool all = true;
      for (const Joint& joint : joints_) {
        if (joint.feedback.booted) continue;
        all = false;
        if (elapsed > config_.boot_timeout) {
          enter_fault(Cia402Fault::BootTimeout, where(joint) + ": no boot-up message within " +
                                                    std::to_string(config_.boot_timeout) +
                                                    " s after NMT reset communication");
          return;
        }
      }
      if (all) enter_state(Cia402MasterState::Configuring, t);
      if (!all) return;
      [[fallthrough]];
    }
    case Cia402MasterState::Configuring: {
      bool all = true;
      for (Joint& joint : joints_) {
        if (joint.step >= static_cast<int>(joint.program.size())) continue;
        all = false;
        const SdoStep& step = joint.program[joint.step];
        if (joint.request_pending) {
          if (t - joint.request_time > config_.sdo_timeout) {
            const char* verb =
                step.request.kind == canopen::SdoRequest::Kind::Upload ? "read" : "write";
            enter_fault(Cia402Fault::SdoTimeout,
                        where(joint) + ": SDO " + verb + " " + hex(step.request.index, 4) + ":" +
                            hex(step.request.subindex, 2) + " got no answer within " +
                            std::to_string(config_.sdo_timeout) + " s");
            return;
          }
          continue;
        }
        queue(canopen::encode_sdo_request(joint.config.node_id, step.request));
        joint.request_pending = true;
        joint.request_time = t;
      }
      if (!all) return;
      for (Joint& joint : joints_) {
        queue(canopen::encode_nmt(canopen::NmtCommand::Start, joint.config.node_id));
        joint.last_heartbeat = t;
      }
      enter_state(Cia402MasterState::Starting, t);
      return;
    }
    case Cia402MasterState::Starting: {
      bool all = true;
      for (const Joint& joint : joints_) {
        if (joint.feedback.nmt == canopen::NmtState::Operational) continue;
        all = false;
        if (elapsed > config_.nmt_start_timeout) {
          enter_fault(Cia402Fault::NmtStartTimeout,
                      where(joint) + ": still " + canopen::nmt_state_name(joint.feedback.nmt) +
                          " " + std::to_string(config_.nmt_start_timeout) +
                          " s after NMT start (heartbeat)");
          return;
        }
      }
      if (!all) return;
      for (Joint& joint : joints_) joint.last_tpdo1 = t;
      enter_state(Cia402MasterState::Enabling, t);
      break;  // first cyclic frames below
    }
    default: break;
  }

  // Cyclic states: supervision, then RPDOs and SYNC.
  for (Joint& joint : joints_) {
    if (t - joint.last_heartbeat > config_.heartbeat_timeout) {
      enter_fault(Cia402Fault::HeartbeatLost,
                  where(joint) + ": heartbeat lost (none for " +
                      std::to_string(t - joint.last_heartbeat) + " s, timeout " +
                      std::to_string(config_.heartbeat_timeout) + " s)");
    } else if (joint.feedback.nmt != canopen::NmtState::Operational) {
      enter_fault(Cia402Fault::NmtStateLost, where(joint) + ": heartbeat reports " +
                                                 canopen::nmt_state_name(joint.feedback.nmt));
    } else if (state_ != Cia402MasterState::Fault && state_ != Cia402MasterState::Stopped &&
               t - joint.last_tpdo1 > config_.feedback_timeout) {
      enter_fault(Cia402Fault::FeedbackTimeout,
                  where(joint) + ": no TPDO1 feedback for " + std::to_string(t - joint.last_tpdo1) +
                      " s (timeout " + std::to_string(config_.feedback_timeout) + " s)");
    } else if ((state_ == Cia402MasterState::Running || state_ == Cia402MasterState::QuickStop) &&
               (joint.feedback.state == PowerState::Fault ||
                joint.feedback.state == PowerState::FaultReactionActive)) {
      const std::uint16_t code = joint.feedback.emergency_code;
      enter_fault(Cia402Fault::DriveFault, where(joint) + ": drive reports " +
                                               cia402::power_state_name(joint.feedback.state) +
                                               " (statusword " + hex(joint.feedback.statusword, 4) +
                                               ", EMCY " + hex(code, 4) + " " +
                                               canopen::emergency_code_text(code) + ")");
    } else if (state_ == Cia402MasterState::Running &&
               joint.feedback.state != PowerState::OperationEnabled) {
      enter_fault(Cia402Fault::DriveLeftOperation,
                  where(joint) + ": drive left Operation enabled without a fault (now '" +
                      cia402::power_state_name(joint.feedback.state) + "', statusword " +
                      hex(joint.feedback.statusword, 4) + ")");
    }
  }
  if (state_ == Cia402MasterState::Enabling) {
    bool all = true;
    for (const Joint& joint : joints_)
      if (joint.feedback.state != PowerState::OperationEnabled) all = false;
    if (all) {
      enter_state(Cia402MasterState::Running, t);
    } else if (t - state_since_ > config_.enable_timeout) {
      for (const Joint& joint : joints_) {
        if (joint.feedback.state == PowerState::OperationEnabled) continue;
        enter_fault(Cia402Fault::EnableTimeout,
                    where(joint) + ": state machine stuck in '" +
                        cia402::power_state_name(joint.feedback.state) + "' after " +
                        std::to_string(config_.enable_timeout) + " s (controlword " +
                        hex(joint.controlword, 4) + ", statusword " +
                        hex(joint.feedback.statusword, 4) + ")");
        break;
      }
    }
  }
  send_cyclic(t);
}

}  // namespace trajcal::can
