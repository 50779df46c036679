#include "hardware/simulated_drives.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include "problems/error.hpp"

namespace trajcal::can {

namespace {

constexpr double kNever = 1e300;

void require(bool ok, const char* where, const char* field, const char* what, double value) {
  if (!ok)
    throw Error(std::string(where) + ": " + field + " must be " + what + " (got " +
                std::to_string(value) + ")");
}

// The load inertia at the gearbox output reaches the motor divided by G^2.
PcrMotorParameters with_load(PcrMotorParameters motor, double load_inertia) {
  motor.rotor_inertia += load_inertia / (motor.gear_ratio * motor.gear_ratio);
  motor.tendon_deadband = 0.0;
  return motor;
}

double wrap_revs(double revs) {
  const double wrapped = std::fmod(revs + 128.0, 256.0);
  return (wrapped < 0.0 ? wrapped + 256.0 : wrapped) - 128.0;
}

std::int32_t saturate_counts(double counts) {
  constexpr double lo = static_cast<double>(std::numeric_limits<std::int32_t>::min());
  constexpr double hi = static_cast<double>(std::numeric_limits<std::int32_t>::max());
  return static_cast<std::int32_t>(std::clamp(std::round(counts), lo, hi));
}

}  // namespace

// --- SimulatedOdriBoard ----------------------------------------------------------------------

void SimulatedOdriBoardConfig::validate() const {
  const char* where = "simulated odri board";
  motor.validate();
  require(
      id_offset % odri::kBoardIdStride == 0 && id_offset < odri::kMaxBoards * odri::kBoardIdStride,
      where, "id_offset", "board_index * 0x100 (index 0..7)", id_offset);
  require(std::isfinite(load_inertia) && load_inertia >= 0, where, "load_inertia", "non-negative",
          load_inertia);
  require(std::isfinite(load_torque), where, "load_torque", "finite", load_torque);
  for (double angle : initial_angle)
    require(std::isfinite(angle), where, "initial_angle", "finite", angle);
  require(std::isfinite(ready_delay) && ready_delay >= 0, where, "ready_delay", "non-negative",
          ready_delay);
  require(std::isfinite(feedback_period) && feedback_period > 0, where, "feedback_period",
          "positive", feedback_period);
  require(std::isfinite(status_period) && status_period > 0, where, "status_period", "positive",
          status_period);
}

SimulatedOdriBoard::SimulatedOdriBoard(SimulatedOdriBoardConfig config) : config_(config) {
  config_.validate();
  for (int m = 0; m < 2; ++m) {
    plants_[m] =
        PcrMotorPlant(with_load(config_.motor, config_.load_inertia), config_.initial_angle[m]);
    index_revs_[m] = std::floor(config_.initial_angle[m] / odri::kRadPerRev);
  }
}

void SimulatedOdriBoard::on_frame(const Frame& frame) {
  ++counters_.frames_seen;
  odri::HostMessage message;
  switch (odri::decode_host_message(frame, message, config_.id_offset)) {
    case odri::DecodeResult::NotForUs: return;
    case odri::DecodeResult::Malformed: ++counters_.malformed; return;
    case odri::DecodeResult::Ok: break;
  }
  ++counters_.frames_for_us;
  received_since_step_ = true;
  if (message.type == odri::HostMessage::Type::CurrentReference) {
    reference_ = message.current;
  } else {
    handle_command(message.command);
  }
}

void SimulatedOdriBoard::handle_command(const odri::Command& command) {
  using odri::CommandCode;
  const bool on = command.value != 0;
  switch (command.code) {
    case CommandCode::EnableSystem:
      if (on) {
        status_.system_enabled = true;
      } else {
        status_ = odri::Status{};  // also clears a latched error (our choice, see header)
        reference_ = {0.0, 0.0};
        enable_pending_ = {false, false};
      }
      return;
    case CommandCode::EnableMotor1:
    case CommandCode::EnableMotor2: {
      const int m = command.code == CommandCode::EnableMotor1 ? 0 : 1;
      if (on && status_.system_enabled && status_.error == odri::ErrorCode::None) {
        if (!status_.motor_enabled[m]) enable_pending_[m] = true;
        status_.motor_enabled[m] = true;
      } else if (!on) {
        status_.motor_enabled[m] = status_.motor_ready[m] = false;
      }
      return;
    }
    case CommandCode::SendCurrent: send_current_ = on; return;
    case CommandCode::SendPosition: send_position_ = on; return;
    case CommandCode::SendVelocity: send_velocity_ = on; return;
    case CommandCode::SendAdc: send_adc_ = on; return;
    case CommandCode::SendEncoderIndex: send_index_ = on; return;
    case CommandCode::SendAll:
      send_current_ = send_position_ = send_velocity_ = send_adc_ = send_index_ = on;
      return;
    case CommandCode::SetReceiveTimeout:
      receive_timeout_ms_ = static_cast<int>(std::min<std::uint32_t>(command.value, 60000));
      return;
    case CommandCode::EnablePositionRolloverError: rollover_error_ = on; return;
  }
  ++counters_.unknown;
}

void SimulatedOdriBoard::latch_error(odri::ErrorCode error) {
  if (status_.error != odri::ErrorCode::None) return;
  status_.error = error;
  status_.motor_enabled = {false, false};
  status_.motor_ready = {false, false};
  enable_pending_ = {false, false};
  reference_ = {0.0, 0.0};
}

void SimulatedOdriBoard::emit(FrameSink& sink, const Frame& frame, double t) {
  if (t >= drop_from_) return;
  sink.emit(frame);
  ++counters_.frames_sent;
}

void SimulatedOdriBoard::set_load_torque(int motor, double torque) {
  if (motor != 0 && motor != 1)
    throw Error("simulated odri board: motor must be 0 or 1, got " + std::to_string(motor));
  if (!std::isfinite(torque))
    throw Error("simulated odri board: load torque of motor " + std::to_string(motor) +
                " must be finite");
  load_input_[motor] = torque;
}

void SimulatedOdriBoard::step(double t, double dt, FrameSink& sink) {
  if (!started_) {
    started_ = true;
    next_status_ = next_feedback_ = last_receive_time_ = t;
  }
  if (received_since_step_) last_receive_time_ = t;
  received_since_step_ = false;
  if (receive_timeout_ms_ > 0 && status_.system_enabled &&
      t - last_receive_time_ > 1e-3 * receive_timeout_ms_)
    latch_error(odri::ErrorCode::ReceiveTimeout);

  for (int m = 0; m < 2; ++m) {
    if (enable_pending_[m]) {
      enable_pending_[m] = false;
      enabled_since_[m] = t;
    }
    if (status_.motor_enabled[m] && !status_.motor_ready[m] &&
        t - enabled_since_[m] >= config_.ready_delay - 1e-12)
      status_.motor_ready[m] = true;
    const bool driving = status_.system_enabled && status_.motor_enabled[m] &&
                         status_.error == odri::ErrorCode::None;
    plants_[m].step(driving ? reference_[m] : 0.0, config_.load_torque + load_input_[m], dt);
    const double revs = plants_[m].measured_position() / odri::kRadPerRev;
    if (std::floor(revs) != index_revs_[m]) index_revs_[m] = std::floor(revs);
    if (rollover_error_ && std::abs(revs) >= 128.0) latch_error(odri::ErrorCode::PositionRollover);
  }

  const double now = t + dt;  // the frames of this step report the state at its end
  if (now >= next_feedback_ - 1e-12) {
    next_feedback_ += config_.feedback_period;
    if (next_feedback_ < now) next_feedback_ = now + config_.feedback_period;
    if (status_.system_enabled) {
      using odri::BoardMessageType;
      Frame frame;
      if (send_current_ && odri::encode_feedback(BoardMessageType::Current, plants_[0].current(),
                                                 plants_[1].current(), frame, config_.id_offset))
        emit(sink, frame, now);
      if (send_position_ &&
          odri::encode_feedback(
              BoardMessageType::Position,
              wrap_revs(plants_[0].measured_position() / odri::kRadPerRev) * odri::kRadPerRev,
              wrap_revs(plants_[1].measured_position() / odri::kRadPerRev) * odri::kRadPerRev,
              frame, config_.id_offset))
        emit(sink, frame, now);
      if (send_velocity_ && odri::encode_feedback(BoardMessageType::Velocity, plants_[0].velocity(),
                                                  plants_[1].velocity(), frame, config_.id_offset))
        emit(sink, frame, now);
      if (send_adc_ && odri::encode_feedback(BoardMessageType::Adc, config_.adc_volts[0],
                                             config_.adc_volts[1], frame, config_.id_offset))
        emit(sink, frame, now);
      if (send_index_ && odri::encode_feedback(BoardMessageType::EncoderIndex,
                                               wrap_revs(index_revs_[0]) * odri::kRadPerRev,
                                               wrap_revs(index_revs_[1]) * odri::kRadPerRev, frame,
                                               config_.id_offset))
        emit(sink, frame, now);
    }
  }
  if (now >= next_status_ - 1e-12) {
    next_status_ += config_.status_period;
    if (next_status_ < now) next_status_ = now + config_.status_period;
    emit(sink, odri::encode_status(status_, config_.id_offset), now);
  }
}

// --- SimulatedCia402Drive --------------------------------------------------------------------

void SimulatedCia402DriveConfig::validate() const {
  const char* where = "simulated cia402 drive";
  canopen::check_node_id(node_id);
  motor.validate();
  require(std::isfinite(counts_per_radian) && counts_per_radian > 0, where, "counts_per_radian",
          "positive", counts_per_radian);
  require(std::isfinite(load_inertia) && load_inertia >= 0, where, "load_inertia", "non-negative",
          load_inertia);
  require(std::isfinite(load_torque), where, "load_torque", "finite", load_torque);
  require(std::isfinite(initial_position), where, "initial_position", "finite", initial_position);
  require(std::isfinite(loop_period) && loop_period > 0, where, "loop_period", "positive",
          loop_period);
  require(std::isfinite(position_gain) && position_gain > 0, where, "position_gain", "positive",
          position_gain);
  require(std::isfinite(velocity_bandwidth) && velocity_bandwidth > 0, where, "velocity_bandwidth",
          "positive", velocity_bandwidth);
  require(std::isfinite(sync_period) && sync_period > 0, where, "sync_period", "positive",
          sync_period);
  require(std::isfinite(quick_stop_deceleration) && quick_stop_deceleration > 0, where,
          "quick_stop_deceleration", "positive", quick_stop_deceleration);
  require(std::isfinite(boot_time) && boot_time >= 0, where, "boot_time", "non-negative",
          boot_time);
  require(std::isfinite(rated_current) && rated_current > 0, where, "rated_current", "positive",
          rated_current);
}

PcrMotorParameters SimulatedCia402Drive::default_motor() {
  PcrMotorParameters motor;
  motor.torque_constant = 0.05;
  motor.rotor_inertia = 1e-5;
  motor.viscous_friction = 1e-5;
  motor.coulomb_friction = 5e-3;
  motor.coulomb_velocity = 0.5;
  motor.gear_ratio = 100.0;
  motor.current_limit = 10.0;
  motor.encoder_counts_per_rev = 0;  // the joint counts quantise instead
  return motor;
}

SimulatedCia402Drive::SimulatedCia402Drive(SimulatedCia402DriveConfig config) : config_(config) {
  config_.validate();
  plant_ = PcrMotorPlant(with_load(config_.motor, config_.load_inertia),
                         config_.initial_position * config_.motor.gear_ratio);
  reset_application();
  reset_communication();
}

double SimulatedCia402Drive::position() const {
  return plant_.angle() / config_.motor.gear_ratio;
}
double SimulatedCia402Drive::velocity() const {
  return plant_.velocity() / config_.motor.gear_ratio;
}
std::int32_t SimulatedCia402Drive::position_counts() const {
  return saturate_counts(plant_.measured_position() / config_.motor.gear_ratio *
                         config_.counts_per_radian);
}
std::int32_t SimulatedCia402Drive::velocity_counts() const {
  return saturate_counts(velocity() * config_.counts_per_radian);
}

std::uint16_t SimulatedCia402Drive::statusword() const {
  std::uint16_t word = cia402::statusword_state_bits(power_) | cia402::kStatusRemote;
  if (following_error_) word |= cia402::kStatusFollowingError;
  return word;
}

void SimulatedCia402Drive::inject_fault_at(double t, std::uint16_t error_code) {
  inject_fault_time_ = t;
  inject_fault_code_ = error_code;
}

void SimulatedCia402Drive::apply_external_torque(double t_from, double torque, double t_until) {
  if (!std::isfinite(t_from) || !std::isfinite(torque) || std::isnan(t_until) ||
      !(t_until > t_from))
    throw Error(
        "simulated cia402 drive: external torque needs finite t_from < t_until and a "
        "finite torque");
  if (external_count_ >= kMaxExternalTorques)
    throw Error("simulated cia402 drive: at most " + std::to_string(kMaxExternalTorques) +
                " external torque steps");
  external_[external_count_++] = {t_from, t_until, torque};
}

void SimulatedCia402Drive::set_external_torque_input(double torque) {
  external_input_ = std::isfinite(torque) ? torque : 0.0;
}

double SimulatedCia402Drive::external_torque(double t) const {
  double sum = external_input_;
  for (int i = 0; i < external_count_; ++i)
    if (t >= external_[i].from && t < external_[i].until) sum += external_[i].torque;
  return sum;
}

double SimulatedCia402Drive::rated_torque() const {
  return config_.motor.torque_constant * config_.rated_current;
}

cia402::Tpdo2 SimulatedCia402Drive::tpdo2() const {
  cia402::Tpdo2 pdo;
  pdo.velocity_actual = velocity_counts();
  pdo.has_torque = mapping_count_[2] == cia402::kTpdo2Entries.size();
  pdo.current_actual = cia402::per_mille(reported_current_, config_.rated_current);
  pdo.torque_actual =
      cia402::per_mille(config_.motor.torque_constant * reported_current_, rated_torque());
  return pdo;
}

void SimulatedCia402Drive::delay_feedback_cycles(int cycles) {
  if (cycles < 0 || cycles > kMaxFeedbackDelay)
    throw Error("simulated cia402 drive: feedback delay " + std::to_string(cycles) +
                " cycles out of range [0, " + std::to_string(kMaxFeedbackDelay) + "]");
  feedback_delay_ = cycles;
}

void SimulatedCia402Drive::reset_communication() {
  mapping_count_ = {2, 2, 1};
  heartbeat_ms_ = 0;
  nmt_ = canopen::NmtState::Initialising;
  boot_pending_ = true;
  boot_at_ = time_ + config_.boot_time;
  sync_pending_ = false;
  reply_count_ = 0;
  tpdo_written_ = 0;
}

void SimulatedCia402Drive::reset_application() {
  mode_ = 0;
  following_window_ = cia402::kFollowingErrorWindowOff;
  controlword_ = 0;
  power_ = cia402::PowerState::NotReadyToSwitchOn;
  error_code_ = 0;
  following_error_ = false;
  target_counts_ = position_counts();
  setpoint_counts_ = previous_setpoint_counts_ = interpolated_setpoint_counts_ = target_counts_;
  velocity_integral_ = 0.0;
}

void SimulatedCia402Drive::queue_reply(const Frame& frame) {
  if (reply_count_ < kReplyCapacity) replies_[reply_count_++] = frame;
}

void SimulatedCia402Drive::sdo_abort(std::uint16_t index, std::uint8_t sub, std::uint32_t code) {
  canopen::SdoResponse response;
  response.kind = canopen::SdoResponse::Kind::Abort;
  response.index = index;
  response.subindex = sub;
  response.abort_code = code;
  queue_reply(canopen::encode_sdo_response(config_.node_id, response));
}

void SimulatedCia402Drive::on_frame(const Frame& frame) {
  ++counters_.frames_seen;
  const int node = config_.node_id;
  if (canopen::is_sync(frame)) {
    ++counters_.frames_for_us;
    if (nmt_ == canopen::NmtState::Operational) sync_pending_ = true;
    return;
  }
  if (frame.id == canopen::kNmtId) {
    canopen::NmtCommand command;
    const canopen::DecodeResult result = canopen::decode_nmt(frame, node, command);
    if (result == canopen::DecodeResult::Malformed) ++counters_.malformed;
    if (result != canopen::DecodeResult::Ok) return;
    ++counters_.frames_for_us;
    if (nmt_ == canopen::NmtState::Initialising && command != canopen::NmtCommand::ResetNode)
      return;
    switch (command) {
      case canopen::NmtCommand::Start: nmt_ = canopen::NmtState::Operational; break;
      case canopen::NmtCommand::Stop: nmt_ = canopen::NmtState::Stopped; break;
      case canopen::NmtCommand::EnterPreOperational:
        nmt_ = canopen::NmtState::PreOperational;
        break;
      case canopen::NmtCommand::ResetNode:
        reset_application();
        reset_communication();
        break;
      case canopen::NmtCommand::ResetCommunication: reset_communication(); break;
      default: ++counters_.unknown; break;
    }
    return;
  }
  if (frame.id == canopen::kRpdo1Base + static_cast<std::uint32_t>(node)) {
    cia402::Rpdo1 pdo;
    if (cia402::decode_rpdo1(frame, node, pdo) != canopen::DecodeResult::Ok) {
      ++counters_.malformed;
      return;
    }
    ++counters_.frames_for_us;
    if (nmt_ != canopen::NmtState::Operational || mapping_count_[0] != 2) return;
    target_counts_ = pdo.target_position;
    apply_controlword(pdo.controlword);
    return;
  }
  if (frame.id == canopen::kSdoRequestBase + static_cast<std::uint32_t>(node)) {
    if (nmt_ != canopen::NmtState::PreOperational && nmt_ != canopen::NmtState::Operational) {
      return;
    }
    handle_sdo(frame);
  }
}

void SimulatedCia402Drive::handle_sdo(const Frame& frame) {
  using canopen::SdoRequest;
  namespace abort = canopen::sdo_abort;
  SdoRequest request;
  switch (canopen::decode_sdo_request(frame, config_.node_id, request)) {
    case canopen::DecodeResult::Ok: break;
    case canopen::DecodeResult::Unsupported:
      ++counters_.frames_for_us;
      ++counters_.unknown;
      sdo_abort(static_cast<std::uint16_t>(frame.data[1] | (frame.data[2] << 8)), frame.data[3],
                abort::kCommandSpecifierInvalid);
      return;
    default: ++counters_.malformed; return;
  }
  ++counters_.frames_for_us;
  const std::uint16_t index = request.index;
  const std::uint8_t sub = request.subindex;
  const bool write = request.kind == SdoRequest::Kind::Download;

  // Size of each object [bytes] and whether it is writable.
  int size = 0;
  bool writable = false;
  int mapping = -1;
  switch (index) {
    case cia402::kErrorCode: size = 2; break;
    case cia402::kControlword: size = 2, writable = true; break;
    case cia402::kStatusword: size = 2; break;
    case cia402::kModesOfOperation: size = 1, writable = true; break;
    case cia402::kModesOfOperationDisplay: size = 1; break;
    case cia402::kPositionActual: size = 4; break;
    case cia402::kFollowingErrorWindow: size = 4, writable = true; break;
    case cia402::kVelocityActual: size = 4; break;
    case cia402::kTargetPosition: size = 4, writable = true; break;
    case cia402::kHeartbeatTime: size = 2, writable = true; break;
    case cia402::kMotorRatedCurrent: size = 4; break;
    case cia402::kMotorRatedTorque: size = 4; break;
    case cia402::kTorqueActual: size = 2; break;
    case cia402::kCurrentActual: size = 2; break;
    case cia402::kGearRatio: size = sub == 0 ? 1 : 4; break;
    case cia402::kRpdo1Mapping: mapping = 0; break;
    case cia402::kTpdo1Mapping: mapping = 1; break;
    case cia402::kTpdo2Mapping: mapping = 2; break;
    default: sdo_abort(index, sub, abort::kObjectDoesNotExist); return;
  }

  canopen::SdoResponse response;
  response.index = index;
  response.subindex = sub;
  if (mapping >= 0) {
    const std::uint32_t* entries = mapping == 0   ? cia402::kRpdo1Entries.data()
                                   : mapping == 1 ? cia402::kTpdo1Entries.data()
                                                  : cia402::kTpdo2Entries.data();
    const int fixed = mapping == 0   ? static_cast<int>(cia402::kRpdo1Entries.size())
                      : mapping == 1 ? static_cast<int>(cia402::kTpdo1Entries.size())
                                     : static_cast<int>(cia402::kTpdo2Entries.size());
    if (sub > fixed) return sdo_abort(index, sub, abort::kSubindexDoesNotExist);
    const int expected_size = sub == 0 ? 1 : 4;
    if (!write) {
      response.kind = canopen::SdoResponse::Kind::UploadData;
      response.size = static_cast<std::uint8_t>(expected_size);
      response.value = sub == 0 ? mapping_count_[mapping] : entries[sub - 1];
      queue_reply(canopen::encode_sdo_response(config_.node_id, response));
      return;
    }
    if (request.size != expected_size) return sdo_abort(index, sub, abort::kLengthMismatch);
    if (nmt_ == canopen::NmtState::Operational) return sdo_abort(index, sub, abort::kDeviceState);
    if (sub == 0) {
      const bool velocity_only =
          mapping == 2 &&
          request.value == static_cast<std::uint32_t>(cia402::kTpdo2VelocityOnlyEntries);
      if (request.value != 0 && request.value != static_cast<std::uint32_t>(fixed) &&
          !velocity_only)
        return sdo_abort(index, sub, abort::kMappingTooLong);
      mapping_count_[mapping] = static_cast<std::uint8_t>(request.value);
    } else {
      if (mapping_count_[mapping] != 0) return sdo_abort(index, sub, abort::kDeviceState);
      if (request.value != entries[sub - 1]) return sdo_abort(index, sub, abort::kCannotBeMapped);
    }
    response.kind = canopen::SdoResponse::Kind::DownloadAck;
    queue_reply(canopen::encode_sdo_response(config_.node_id, response));
    return;
  }

  if (sub != 0 && !(index == cia402::kGearRatio && sub <= 2))
    return sdo_abort(index, sub, abort::kSubindexDoesNotExist);
  if (!write) {
    std::uint32_t value = 0;
    const double gear = config_.motor.gear_ratio;
    const bool integer_gear = gear == std::round(gear) && gear < 4e9;
    switch (index) {
      case cia402::kMotorRatedCurrent:
        value = static_cast<std::uint32_t>(std::lround(1e3 * config_.rated_current));  // mA
        break;
      case cia402::kMotorRatedTorque:
        value = static_cast<std::uint32_t>(std::lround(1e3 * rated_torque()));  // mN m
        break;
      case cia402::kTorqueActual: value = static_cast<std::uint16_t>(tpdo2().torque_actual); break;
      case cia402::kCurrentActual:
        value = static_cast<std::uint16_t>(tpdo2().current_actual);
        break;
      case cia402::kGearRatio:
        value = sub == 0 ? 2u
                : sub == 1
                    ? static_cast<std::uint32_t>(integer_gear ? gear : std::round(1e3 * gear))
                    : (integer_gear ? 1u : 1000u);
        break;
      case cia402::kErrorCode: value = error_code_; break;
      case cia402::kControlword: value = controlword_; break;
      case cia402::kStatusword: value = statusword(); break;
      case cia402::kModesOfOperation:
      case cia402::kModesOfOperationDisplay: value = static_cast<std::uint8_t>(mode_); break;
      case cia402::kPositionActual: value = static_cast<std::uint32_t>(position_counts()); break;
      case cia402::kFollowingErrorWindow: value = following_window_; break;
      case cia402::kVelocityActual: value = static_cast<std::uint32_t>(velocity_counts()); break;
      case cia402::kTargetPosition: value = static_cast<std::uint32_t>(target_counts_); break;
      case cia402::kHeartbeatTime: value = heartbeat_ms_; break;
      default: break;
    }
    response.kind = canopen::SdoResponse::Kind::UploadData;
    response.size = static_cast<std::uint8_t>(size);
    response.value = value;
    queue_reply(canopen::encode_sdo_response(config_.node_id, response));
    return;
  }
  if (!writable) return sdo_abort(index, sub, abort::kReadOnly);
  if (request.size != size) return sdo_abort(index, sub, abort::kLengthMismatch);
  switch (index) {
    case cia402::kControlword: apply_controlword(static_cast<std::uint16_t>(request.value)); break;
    case cia402::kModesOfOperation: {
      const auto mode = static_cast<std::int8_t>(request.value & 0xFF);
      if (mode != 0 && mode != cia402::kModeCyclicSynchronousPosition)
        return sdo_abort(index, sub, abort::kInvalidValue);
      mode_ = mode;
      break;
    }
    case cia402::kFollowingErrorWindow: following_window_ = request.value; break;
    case cia402::kTargetPosition: target_counts_ = static_cast<std::int32_t>(request.value); break;
    case cia402::kHeartbeatTime:
      heartbeat_ms_ = static_cast<std::uint16_t>(request.value);
      next_heartbeat_ = time_;
      break;
    default: break;
  }
  response.kind = canopen::SdoResponse::Kind::DownloadAck;
  queue_reply(canopen::encode_sdo_response(config_.node_id, response));
}

void SimulatedCia402Drive::apply_controlword(std::uint16_t controlword) {
  using cia402::ControlCommand;
  using cia402::PowerState;
  const bool reset_edge = (controlword & 0x80) && !(controlword_ & 0x80);
  controlword_ = controlword;
  if (power_ == PowerState::Fault) {
    if (reset_edge) {
      power_ = PowerState::SwitchOnDisabled;
      error_code_ = 0;
      following_error_ = false;
      queue_reply(canopen::encode_emergency(config_.node_id, {0x0000, 0x00}));
    }
    return;
  }
  if (power_ == PowerState::FaultReactionActive || power_ == PowerState::NotReadyToSwitchOn) return;
  if (controlword & 0x80) return;  // fault reset outside Fault: no transition
  const ControlCommand command = cia402::decode_controlword(controlword);
  const PowerState before = power_;
  switch (power_) {
    case PowerState::SwitchOnDisabled:
      if (command == ControlCommand::Shutdown) power_ = PowerState::ReadyToSwitchOn;
      break;
    case PowerState::ReadyToSwitchOn:
      if (command == ControlCommand::SwitchOn) power_ = PowerState::SwitchedOn;
      if (command == ControlCommand::EnableOperation) power_ = PowerState::OperationEnabled;
      if (command == ControlCommand::DisableVoltage || command == ControlCommand::QuickStop)
        power_ = PowerState::SwitchOnDisabled;
      break;
    case PowerState::SwitchedOn:
      if (command == ControlCommand::EnableOperation) power_ = PowerState::OperationEnabled;
      if (command == ControlCommand::Shutdown) power_ = PowerState::ReadyToSwitchOn;
      if (command == ControlCommand::DisableVoltage || command == ControlCommand::QuickStop)
        power_ = PowerState::SwitchOnDisabled;
      break;
    case PowerState::OperationEnabled:
      if (command == ControlCommand::SwitchOn) power_ = PowerState::SwitchedOn;
      if (command == ControlCommand::Shutdown) power_ = PowerState::ReadyToSwitchOn;
      if (command == ControlCommand::DisableVoltage) power_ = PowerState::SwitchOnDisabled;
      if (command == ControlCommand::QuickStop) {
        power_ = PowerState::QuickStopActive;
        stop_velocity_ = velocity();
        stop_holding_ = false;
      }
      break;
    case PowerState::QuickStopActive:
      if (command == ControlCommand::DisableVoltage) power_ = PowerState::SwitchOnDisabled;
      if (command == ControlCommand::EnableOperation) power_ = PowerState::OperationEnabled;
      break;
    default: break;
  }
  if (power_ == PowerState::OperationEnabled && before != PowerState::OperationEnabled) {
    // Enabling holds the present position until the next SYNC latches a target.
    setpoint_counts_ = previous_setpoint_counts_ = interpolated_setpoint_counts_ =
        position_counts();
    velocity_integral_ = 0.0;
  }
}

void SimulatedCia402Drive::enter_fault(std::uint16_t error_code) {
  using cia402::PowerState;
  if (power_ == PowerState::Fault || power_ == PowerState::FaultReactionActive) return;
  error_code_ = error_code;
  const bool was_driving =
      power_ == PowerState::OperationEnabled || power_ == PowerState::QuickStopActive;
  power_ = was_driving ? PowerState::FaultReactionActive : PowerState::Fault;
  stop_velocity_ = velocity();
  stop_holding_ = false;
  queue_reply(canopen::encode_emergency(config_.node_id, {error_code, 0x01}));
}

void SimulatedCia402Drive::emit(FrameSink& sink, const Frame& frame, double t) {
  if (t >= drop_from_) return;
  sink.emit(frame);
  ++counters_.frames_sent;
}

void SimulatedCia402Drive::run_loop(double dt) {
  using cia402::PowerState;
  const PcrMotorParameters& motor = plant_.params();
  const double gear = motor.gear_ratio;
  const double inertia = motor.rotor_inertia;                                      // load included
  const double kv = inertia * config_.velocity_bandwidth / motor.torque_constant;  // A/(rad/s)
  const double ki = kv * config_.velocity_bandwidth / 4.0;
  const double limit = motor.current_limit;
  const int substeps = std::max(1, static_cast<int>(std::ceil(dt / config_.loop_period - 1e-9)));
  const double h = dt / substeps;
  const double increment = setpoint_counts_ - previous_setpoint_counts_;  // over one SYNC period
  for (int k = 0; k < substeps; ++k) {
    const double p = position(), v = velocity();
    double velocity_command = 0.0;
    bool driving = true;
    switch (power_) {
      case PowerState::OperationEnabled: {
        // CSP: the set-point moves linearly from the previous SYNC's target to the last one
        // over one SYNC period (a stepped set-point would make the P loop chatter at the
        // current limit), with the matching velocity feed-forward; it holds when SYNCs stop.
        const double phase = (time_ + k * h - sync_time_) / config_.sync_period;
        const double alpha = std::clamp(phase + h / config_.sync_period, 0.0, 1.0);
        interpolated_setpoint_counts_ = previous_setpoint_counts_ + alpha * increment;
        const double feed_forward =
            phase < 1.0 ? increment / config_.counts_per_radian / config_.sync_period : 0.0;
        velocity_command = config_.position_gain *
                               (interpolated_setpoint_counts_ / config_.counts_per_radian - p) +
                           feed_forward;
        break;
      }
      case PowerState::QuickStopActive:
      case PowerState::FaultReactionActive:
        if (!stop_holding_) {
          const double decrement = config_.quick_stop_deceleration * h;
          stop_velocity_ = std::abs(stop_velocity_) <= decrement
                               ? 0.0
                               : stop_velocity_ - std::copysign(decrement, stop_velocity_);
          velocity_command = stop_velocity_;
          if (stop_velocity_ == 0.0 && std::abs(v) < 1e-3) {
            stop_holding_ = true;
            hold_position_ = p;
            if (power_ == PowerState::FaultReactionActive) power_ = PowerState::Fault;
          }
        } else {
          velocity_command = config_.position_gain * (hold_position_ - p);
        }
        break;
      default: driving = false; break;
    }
    if (power_ == PowerState::Fault) driving = false;
    if (!driving && config_.holding_brake) {
      // The brake holds the joint: no motion, no current, whatever the external torque.
      brake_engaged_ = true;
      velocity_integral_ = 0.0;
      if (plant_.velocity() != 0.0) plant_.reset(plant_.angle(), 0.0);
      current_time_ += h;
      continue;
    }
    brake_engaged_ = false;
    double current = 0.0;
    if (driving) {
      const double error = (velocity_command - v) * gear;  // motor side [rad/s]
      current = kv * error + velocity_integral_;
      if (std::abs(current) < limit) {
        velocity_integral_ = std::clamp(velocity_integral_ + ki * error * h, -limit, limit);
      }
    } else {
      velocity_integral_ = 0.0;
    }
    // The environment's torque pushes the output: it enters as a negative load torque.
    plant_.step(current, config_.load_torque - external_torque(time_ + k * h), h);
    current_integral_ += plant_.current() * h;
    current_time_ += h;
  }
}

void SimulatedCia402Drive::step(double t, double dt, FrameSink& sink) {
  using cia402::PowerState;
  time_ = t;
  const int node = config_.node_id;
  if (boot_pending_ && t >= boot_at_) {
    boot_pending_ = false;
    nmt_ = canopen::NmtState::PreOperational;
    if (power_ == PowerState::NotReadyToSwitchOn) power_ = PowerState::SwitchOnDisabled;
    emit(sink, canopen::encode_heartbeat(node, canopen::NmtState::Initialising), t);
  }
  if (t >= inject_fault_time_) {
    inject_fault_time_ = kNever;
    enter_fault(inject_fault_code_);
  }
  const std::array<Frame, 2>* tpdos_due = nullptr;
  if (sync_pending_) {
    sync_pending_ = false;
    const std::int32_t actual = position_counts();
    if (power_ == PowerState::OperationEnabled &&
        following_window_ != cia402::kFollowingErrorWindowOff &&
        std::abs(setpoint_counts_ - actual) > static_cast<double>(following_window_)) {
      following_error_ = true;
      enter_fault(0x8611);
    }
    std::array<Frame, 2>& slot = tpdo_history_[tpdo_written_ % tpdo_history_.size()];
    slot[0] = cia402::encode_tpdo1(node, {statusword(), actual});
    reported_current_ = current_time_ > 0.0 ? current_integral_ / current_time_ : 0.0;
    current_integral_ = current_time_ = 0.0;
    slot[1] = cia402::encode_tpdo2(node, tpdo2());
    ++tpdo_written_;
    if (tpdo_written_ > feedback_delay_)
      tpdos_due = &tpdo_history_[(tpdo_written_ - 1 - feedback_delay_) % tpdo_history_.size()];
    previous_setpoint_counts_ = setpoint_counts_;
    sync_time_ = t;
    if (power_ == PowerState::OperationEnabled && mode_ == cia402::kModeCyclicSynchronousPosition) {
      setpoint_counts_ = target_counts_;
    } else if (power_ != PowerState::OperationEnabled) {
      setpoint_counts_ = previous_setpoint_counts_ = interpolated_setpoint_counts_ = actual;
    }
  }
  // SDO replies and EMCY first: their ids win arbitration over the TPDOs on a real bus.
  for (int i = 0; i < reply_count_; ++i) emit(sink, replies_[i], t);
  reply_count_ = 0;
  if (tpdos_due != nullptr) {
    if (mapping_count_[1] == cia402::kTpdo1Entries.size()) emit(sink, (*tpdos_due)[0], t);
    if (mapping_count_[2] != 0) emit(sink, (*tpdos_due)[1], t);
  }
  if (heartbeat_ms_ > 0 && nmt_ != canopen::NmtState::Initialising && t >= next_heartbeat_) {
    emit(sink, canopen::encode_heartbeat(node, nmt_), t);
    next_heartbeat_ += 1e-3 * heartbeat_ms_;
    if (next_heartbeat_ < t) next_heartbeat_ = t + 1e-3 * heartbeat_ms_;
  }
  run_loop(dt);
}

}  // namespace trajcal::can
