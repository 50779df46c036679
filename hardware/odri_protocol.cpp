#include "hardware/odri_protocol.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include "problems/error.hpp"

namespace trajcal::can {

namespace {

void put_u32_be(std::uint8_t* at, std::uint32_t value) {
  at[0] = static_cast<std::uint8_t>(value >> 24);
  at[1] = static_cast<std::uint8_t>(value >> 16);
  at[2] = static_cast<std::uint8_t>(value >> 8);
  at[3] = static_cast<std::uint8_t>(value);
}

std::uint32_t get_u32_be(const std::uint8_t* at) {
  return (std::uint32_t{at[0]} << 24) | (std::uint32_t{at[1]} << 16) | (std::uint32_t{at[2]} << 8) |
         std::uint32_t{at[3]};
}

Frame classic_frame(std::uint32_t id, std::uint8_t size) {
  Frame frame;
  frame.id = id;
  frame.size = size;
  return frame;
}

// Our ids carry classic data frames with 11-bit ids; anything else on them is malformed.
bool is_plain_classic(const Frame& frame) {
  return !frame.extended && !frame.remote && !frame.fd && !frame.error;
}

bool put_q24_pair(Frame& frame, double first, double second) {
  const odri::Q24 a = odri::to_q24(first), b = odri::to_q24(second);
  if (a.status == odri::Q24Status::NotANumber || b.status == odri::Q24Status::NotANumber)
    return false;
  put_u32_be(frame.data.data(), static_cast<std::uint32_t>(a.raw));
  put_u32_be(frame.data.data() + 4, static_cast<std::uint32_t>(b.raw));
  return true;
}

double q24_at(const Frame& frame, int offset) {
  return odri::from_q24(static_cast<std::int32_t>(get_u32_be(frame.data.data() + offset)));
}

// Motor revolutions wrap at the Q24 range [-128, 128).
double wrap_revs(double revs) {
  const double wrapped = std::fmod(revs + 128.0, 256.0);
  return (wrapped < 0.0 ? wrapped + 256.0 : wrapped) - 128.0;
}

}  // namespace

namespace odri {

std::uint32_t board_id_offset(int board_index) {
  if (board_index < 0 || board_index >= kMaxBoards)
    throw Error("odri: board index " + std::to_string(board_index) + " out of range [0, " +
                std::to_string(kMaxBoards - 1) + "]");
  return static_cast<std::uint32_t>(board_index) * kBoardIdStride;
}

const char* command_code_name(CommandCode code) {
  switch (code) {
    case CommandCode::EnableSystem: return "enable system";
    case CommandCode::EnableMotor1: return "enable motor 1";
    case CommandCode::EnableMotor2: return "enable motor 2";
    case CommandCode::SendCurrent: return "send current";
    case CommandCode::SendPosition: return "send position";
    case CommandCode::SendVelocity: return "send velocity";
    case CommandCode::SendAdc: return "send ADC";
    case CommandCode::SendEncoderIndex: return "send encoder index";
    case CommandCode::SendAll: return "send all";
    case CommandCode::SetReceiveTimeout: return "set CAN receive timeout";
    case CommandCode::EnablePositionRolloverError: return "enable position-rollover error";
  }
  return "unknown";
}

const char* error_code_text(ErrorCode code) {
  switch (code) {
    case ErrorCode::None: return "no error";
    case ErrorCode::Encoder1: return "encoder 1 error";
    case ErrorCode::ReceiveTimeout: return "CAN receive timeout";
    case ErrorCode::CriticalTemperature: return "critical temperature";
    case ErrorCode::PositionConverter: return "position converter error";
    case ErrorCode::PositionRollover: return "position rollover";
    case ErrorCode::Encoder2: return "encoder 2 error";
    case ErrorCode::Other: return "other error";
  }
  return "unknown error";
}

Q24 to_q24(double value) {
  if (std::isnan(value)) return {0, Q24Status::NotANumber};
  const double scaled = std::round(value * kQ24Scale);
  constexpr double lo = static_cast<double>(std::numeric_limits<std::int32_t>::min());
  constexpr double hi = static_cast<double>(std::numeric_limits<std::int32_t>::max());
  if (scaled < lo) return {std::numeric_limits<std::int32_t>::min(), Q24Status::Saturated};
  if (scaled > hi) return {std::numeric_limits<std::int32_t>::max(), Q24Status::Saturated};
  return {static_cast<std::int32_t>(scaled), Q24Status::Ok};
}

double from_q24(std::int32_t raw) {
  return static_cast<double>(raw) / kQ24Scale;
}

std::uint8_t encode_status_byte(const Status& status) {
  std::uint8_t byte = 0;
  if (status.system_enabled) byte |= 0x01;
  if (status.motor_enabled[0]) byte |= 0x02;
  if (status.motor_ready[0]) byte |= 0x04;
  if (status.motor_enabled[1]) byte |= 0x08;
  if (status.motor_ready[1]) byte |= 0x10;
  byte |= static_cast<std::uint8_t>((static_cast<unsigned>(status.error) & 0x7u) << 5);
  return byte;
}

Status decode_status_byte(std::uint8_t byte) {
  Status status;
  status.system_enabled = byte & 0x01;
  status.motor_enabled[0] = byte & 0x02;
  status.motor_ready[0] = byte & 0x04;
  status.motor_enabled[1] = byte & 0x08;
  status.motor_ready[1] = byte & 0x10;
  status.error = static_cast<ErrorCode>((byte >> 5) & 0x7);
  return status;
}

const char* board_message_name(BoardMessageType type) {
  switch (type) {
    case BoardMessageType::Status: return "status";
    case BoardMessageType::Current: return "current";
    case BoardMessageType::Position: return "position";
    case BoardMessageType::Velocity: return "velocity";
    case BoardMessageType::Adc: return "ADC";
    case BoardMessageType::EncoderIndex: return "encoder index";
  }
  return "unknown";
}

Frame encode_command(const Command& command, std::uint32_t id_offset) {
  Frame frame = classic_frame(kCommandId + id_offset, 8);
  put_u32_be(frame.data.data(), static_cast<std::uint32_t>(command.code));
  put_u32_be(frame.data.data() + 4, command.value);
  return frame;
}

bool encode_current_reference(double current_motor1, double current_motor2, Frame& frame,
                              std::uint32_t id_offset) {
  Frame candidate = classic_frame(kCurrentReferenceId + id_offset, 8);
  if (!put_q24_pair(candidate, current_motor1, current_motor2)) return false;
  frame = candidate;
  return true;
}

Frame encode_status(const Status& status, std::uint32_t id_offset) {
  Frame frame = classic_frame(kStatusId + id_offset, 1);
  frame.data[0] = encode_status_byte(status);
  return frame;
}

bool encode_feedback(BoardMessageType type, double motor1, double motor2, Frame& frame,
                     std::uint32_t id_offset) {
  std::uint32_t id = 0;
  double scale = 1.0;  // SI -> board units
  switch (type) {
    case BoardMessageType::Status: return false;
    case BoardMessageType::Current: id = kCurrentId; break;
    case BoardMessageType::Position: id = kPositionId, scale = 1.0 / kRadPerRev; break;
    case BoardMessageType::Velocity: id = kVelocityId, scale = 1.0 / kRadPerSecondPerKrpm; break;
    case BoardMessageType::Adc: id = kAdcId; break;
    case BoardMessageType::EncoderIndex: id = kEncoderIndexId, scale = 1.0 / kRadPerRev; break;
  }
  Frame candidate = classic_frame(id + id_offset, 8);
  if (!put_q24_pair(candidate, motor1 * scale, motor2 * scale)) return false;
  frame = candidate;
  return true;
}

DecodeResult decode_board_message(const Frame& frame, BoardMessage& out, std::uint32_t id_offset) {
  if (frame.id < id_offset || frame.extended) return DecodeResult::NotForUs;
  const std::uint32_t id = frame.id - id_offset;
  double scale = 1.0;  // board units -> SI
  BoardMessageType type;
  switch (id) {
    case kStatusId: type = BoardMessageType::Status; break;
    case kCurrentId: type = BoardMessageType::Current; break;
    case kPositionId: type = BoardMessageType::Position, scale = kRadPerRev; break;
    case kVelocityId: type = BoardMessageType::Velocity, scale = kRadPerSecondPerKrpm; break;
    case kAdcId: type = BoardMessageType::Adc; break;
    case kEncoderIndexId: type = BoardMessageType::EncoderIndex, scale = kRadPerRev; break;
    default: return DecodeResult::NotForUs;
  }
  if (!is_plain_classic(frame)) return DecodeResult::Malformed;
  if (type == BoardMessageType::Status) {
    if (frame.size < 1) return DecodeResult::Malformed;
    out.type = type;
    out.status = decode_status_byte(frame.data[0]);
    return DecodeResult::Ok;
  }
  if (frame.size != 8) return DecodeResult::Malformed;
  out.type = type;
  out.values = {q24_at(frame, 0) * scale, q24_at(frame, 4) * scale};
  return DecodeResult::Ok;
}

DecodeResult decode_host_message(const Frame& frame, HostMessage& out, std::uint32_t id_offset) {
  if (frame.id < id_offset || frame.extended) return DecodeResult::NotForUs;
  const std::uint32_t id = frame.id - id_offset;
  if (id != kCommandId && id != kCurrentReferenceId) return DecodeResult::NotForUs;
  if (!is_plain_classic(frame) || frame.size != 8) return DecodeResult::Malformed;
  if (id == kCommandId) {
    out.type = HostMessage::Type::Command;
    out.command.code = static_cast<CommandCode>(get_u32_be(frame.data.data()));
    out.command.value = get_u32_be(frame.data.data() + 4);
  } else {
    out.type = HostMessage::Type::CurrentReference;
    out.current = {q24_at(frame, 0), q24_at(frame, 4)};
  }
  return DecodeResult::Ok;
}

}  // namespace odri

// --- OdriMaster ------------------------------------------------------------------------------

void OdriMasterConfig::validate() const {
  auto fail = [](const std::string& what) { throw Error("odri master config: " + what); };
  if (id_offset % odri::kBoardIdStride != 0 || id_offset >= odri::kMaxBoards * odri::kBoardIdStride)
    fail("id_offset " + std::to_string(id_offset) + " is not board_index * 0x100 (index 0..7)");
  if (!(std::isfinite(ready_timeout) && ready_timeout > 0))
    fail("ready_timeout must be positive (got " + std::to_string(ready_timeout) + ")");
  if (!(std::isfinite(feedback_timeout) && feedback_timeout > 0))
    fail("feedback_timeout must be positive (got " + std::to_string(feedback_timeout) + ")");
  if (board_receive_timeout_ms < 0)
    fail("board_receive_timeout_ms must be non-negative (got " +
         std::to_string(board_receive_timeout_ms) + ")");
  if (!(std::isfinite(current_limit) && current_limit > 0 && current_limit < 128))
    fail("current_limit must be in (0, 128) A (got " + std::to_string(current_limit) + ")");
}

const char* odri_master_state_name(OdriMasterState state) {
  switch (state) {
    case OdriMasterState::Idle: return "idle";
    case OdriMasterState::Starting: return "starting";
    case OdriMasterState::Running: return "running";
    case OdriMasterState::Stopped: return "stopped";
    case OdriMasterState::Fault: return "fault";
  }
  return "unknown";
}

const char* odri_fault_name(OdriFault fault) {
  switch (fault) {
    case OdriFault::None: return "none";
    case OdriFault::ReadyTimeout: return "ready timeout";
    case OdriFault::FeedbackTimeout: return "feedback timeout";
    case OdriFault::BoardError: return "board error";
    case OdriFault::SystemDisabled: return "system disabled";
    case OdriFault::InvalidCommand: return "invalid command";
  }
  return "unknown";
}

OdriMaster::OdriMaster(OdriMasterConfig config) : config_(config) {
  config_.validate();
  fault_reason_.reserve(256);
}

std::string OdriMaster::where() const {
  return "odri board " + std::to_string(config_.id_offset / odri::kBoardIdStride);
}

void OdriMaster::queue(const Frame& frame) {
  if (outgoing_count_ == kQueueCapacity) {
    ++counters_.outgoing_overflows;  // drop the oldest: the newest command is the one that counts
    outgoing_head_ = (outgoing_head_ + 1) % kQueueCapacity;
    --outgoing_count_;
  }
  outgoing_[(outgoing_head_ + outgoing_count_) % kQueueCapacity] = frame;
  ++outgoing_count_;
  ++counters_.frames_queued;
}

void OdriMaster::queue_command(odri::CommandCode code, std::uint32_t value) {
  queue(odri::encode_command({code, value}, config_.id_offset));
}

void OdriMaster::queue_current(double motor1, double motor2) {
  Frame frame;
  if (odri::encode_current_reference(motor1, motor2, frame, config_.id_offset)) queue(frame);
}

void OdriMaster::start(double t) {
  using odri::CommandCode;
  fault_ = OdriFault::None;
  fault_reason_.clear();
  reference_ = {0.0, 0.0};
  queue_command(CommandCode::EnableSystem, 1);
  queue_current(0.0, 0.0);
  queue_command(CommandCode::SendAll, 1);
  if (config_.board_receive_timeout_ms > 0)
    queue_command(CommandCode::SetReceiveTimeout,
                  static_cast<std::uint32_t>(config_.board_receive_timeout_ms));
  if (config_.position_rollover_error) queue_command(CommandCode::EnablePositionRolloverError, 1);
  queue_command(CommandCode::EnableMotor1, 1);
  queue_command(CommandCode::EnableMotor2, 1);
  state_ = OdriMasterState::Starting;
  start_time_ = t;
  last_position_time_ = t;
  position_since_update_ = false;
}

void OdriMaster::stop() {
  reference_ = {0.0, 0.0};
  queue_command(odri::CommandCode::EnableSystem, 0);
  queue_current(0.0, 0.0);
  if (state_ != OdriMasterState::Fault) state_ = OdriMasterState::Stopped;
}

bool OdriMaster::set_current_reference(double motor1, double motor2) {
  if (std::isnan(motor1) || std::isnan(motor2)) {
    enter_fault(OdriFault::InvalidCommand, where() + ": NaN current reference refused");
    return false;
  }
  const double limit = config_.current_limit;
  reference_ = {std::clamp(motor1, -limit, limit), std::clamp(motor2, -limit, limit)};
  return true;
}

void OdriMaster::enter_fault(OdriFault fault, const std::string& reason) {
  if (state_ == OdriMasterState::Fault) return;
  fault_ = fault;
  fault_reason_ = reason;
  stop();
  state_ = OdriMasterState::Fault;
}

void OdriMaster::on_frame(const Frame& frame) {
  ++counters_.frames_received;
  odri::BoardMessage message;
  switch (odri::decode_board_message(frame, message, config_.id_offset)) {
    case odri::DecodeResult::NotForUs: ++counters_.not_for_us; return;
    case odri::DecodeResult::Malformed: ++counters_.malformed; return;
    case odri::DecodeResult::Ok: break;
  }
  switch (message.type) {
    case odri::BoardMessageType::Status:
      feedback_.status = message.status;
      ++feedback_.status_frames;
      status_since_update_ = true;
      break;
    case odri::BoardMessageType::Current: feedback_.current = message.values; break;
    case odri::BoardMessageType::Position:
      for (int m = 0; m < 2; ++m) {
        const double revs = message.values[m] / odri::kRadPerRev;
        unwrapped_revs_[m] =
            have_position_ ? unwrapped_revs_[m] + wrap_revs(revs - last_wrapped_revs_[m]) : revs;
        last_wrapped_revs_[m] = revs;
        feedback_.position[m] = unwrapped_revs_[m] * odri::kRadPerRev;
      }
      have_position_ = true;
      ++feedback_.position_frames;
      position_since_update_ = true;
      break;
    case odri::BoardMessageType::Velocity: feedback_.velocity = message.values; break;
    case odri::BoardMessageType::Adc: feedback_.adc = message.values; break;
    case odri::BoardMessageType::EncoderIndex: break;
  }
}

void OdriMaster::update(double t) {
  if (position_since_update_) last_position_time_ = t;
  position_since_update_ = false;
  const bool new_status = status_since_update_;
  status_since_update_ = false;
  if (state_ != OdriMasterState::Starting && state_ != OdriMasterState::Running) return;
  const odri::Status& status = feedback_.status;
  if (new_status && status.error != odri::ErrorCode::None) {
    enter_fault(OdriFault::BoardError, where() + ": status reports error " +
                                           std::to_string(static_cast<int>(status.error)) + " (" +
                                           odri::error_code_text(status.error) + ")");
    return;
  }
  if (state_ == OdriMasterState::Starting) {
    if (new_status && status.system_enabled && status.motor_ready[0] && status.motor_ready[1]) {
      state_ = OdriMasterState::Running;
      last_position_time_ = t;
    } else if (t - start_time_ > config_.ready_timeout) {
      enter_fault(OdriFault::ReadyTimeout,
                  where() + ": start sequence: motors not ready after " +
                      std::to_string(config_.ready_timeout) + " s (system " +
                      (status.system_enabled ? "enabled" : "disabled") + ", motor 1 " +
                      (status.motor_ready[0] ? "ready" : "not ready") + ", motor 2 " +
                      (status.motor_ready[1] ? "ready" : "not ready") + ", " +
                      std::to_string(feedback_.status_frames) + " status frames received)");
      return;
    }
  } else {
    if (new_status && !status.system_enabled) {
      enter_fault(OdriFault::SystemDisabled, where() + ": status reports the system disabled");
      return;
    }
    if (t - last_position_time_ > config_.feedback_timeout) {
      enter_fault(OdriFault::FeedbackTimeout,
                  where() + ": no position frame for " + std::to_string(t - last_position_time_) +
                      " s (watchdog " + std::to_string(config_.feedback_timeout) + " s)");
      return;
    }
  }
  // The reference every cycle also keeps the board's CAN receive timeout fed.
  queue_current(state_ == OdriMasterState::Running ? reference_[0] : 0.0,
                state_ == OdriMasterState::Running ? reference_[1] : 0.0);
}

int OdriMaster::poll_outgoing(Frame* out, int max_frames) {
  int n = 0;
  while (n < max_frames && outgoing_count_ > 0) {
    out[n++] = outgoing_[outgoing_head_];
    outgoing_head_ = (outgoing_head_ + 1) % kQueueCapacity;
    --outgoing_count_;
  }
  return n;
}

void OdriMaster::exchange(Transport& transport, double t) {
  Frame frame;
  while (transport.receive(frame, 0.0) == TransportStatus::Ok) on_frame(frame);
  update(t);
  while (outgoing_count_ > 0) {
    if (transport.send(outgoing_[outgoing_head_]) != TransportStatus::Ok) break;
    outgoing_head_ = (outgoing_head_ + 1) % kQueueCapacity;
    --outgoing_count_;
  }
}

}  // namespace trajcal::can
