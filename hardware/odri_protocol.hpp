#pragma once
// ODRI micro-driver CAN protocol (the PCR motor units; ../shared/DESIGN.md "CAN"): the frame
// codecs and `OdriMaster`, the host side of one board (two motors).
//
// Wire format (1 Mbit/s, 11-bit ids, 8-byte payloads, big-endian):
//   PC -> board   0x000 command: bytes 0..3 = command code (high word), bytes 4..7 = value
//                       (low word), both big-endian uint32;
//                 0x005 current reference: motor 1 in bytes 0..3, motor 2 in bytes 4..7, Q24 A.
//   board -> PC   0x010 status (1 Hz, 1 byte): bit0 system enabled, bit1/bit2 motor 1
//                       enabled/ready, bit3/bit4 motor 2 enabled/ready, bits 5..7 error code;
//                 0x020 current [A], 0x030 position [motor rev], 0x040 velocity [krpm],
//                 0x050 ADC [V], 0x060 encoder index position [motor rev]: all two Q24 values,
//                 motor 1 then motor 2, sent at 1 kHz once enabled by the matching command.
// Error codes (bits 5..7 of the status) follow the ODRI udriver firmware; code 2 is the SPI
// receive timeout there and the CAN receive timeout (command 0x1E) in the CAN build.
//
// Several boards on one bus: ODRI boards all use the ids above, so a bus carries one board
// unless their firmware is built with other ids. Our choice (not ODRI's): board k uses every id
// plus k * 0x100 (`board_id_offset`), which keeps all ids below 0x800 for k <= 7.
//
// Units: SI inside (A, rad, rad/s); the named conversions to motor revolutions and krpm are
// applied in the codecs (`decode_board_message`, `encode_feedback`).
//
// Q24 (value * 2^24 in an int32, range [-128, 128)): `to_q24` rounds to the nearest step,
// saturates out-of-range values (and +-inf) to INT32_MIN / INT32_MAX and flags them; NaN is
// rejected (status NotANumber, raw 0). The encoders of frames that carry commands refuse NaN
// (they return false and leave the frame untouched): a NaN must never reach a motor.
#include <array>
#include <cstdint>
#include <string>

#include "hardware/can_frame.hpp"
#include "hardware/can_transport.hpp"

namespace trajcal::can {

namespace odri {

inline constexpr std::uint32_t kCommandId = 0x000;
inline constexpr std::uint32_t kCurrentReferenceId = 0x005;
inline constexpr std::uint32_t kStatusId = 0x010;
inline constexpr std::uint32_t kCurrentId = 0x020;
inline constexpr std::uint32_t kPositionId = 0x030;
inline constexpr std::uint32_t kVelocityId = 0x040;
inline constexpr std::uint32_t kAdcId = 0x050;
inline constexpr std::uint32_t kEncoderIndexId = 0x060;
inline constexpr std::uint32_t kBoardIdStride = 0x100;  // ours, see the header comment
inline constexpr int kMaxBoards = 8;

// Throws trajcal::Error unless 0 <= board_index < kMaxBoards.
std::uint32_t board_id_offset(int board_index);

enum class CommandCode : std::uint32_t {
  EnableSystem = 0x01,
  EnableMotor1 = 0x02,
  EnableMotor2 = 0x03,
  SendCurrent = 0x0C,
  SendPosition = 0x0D,
  SendVelocity = 0x0E,
  SendAdc = 0x0F,
  SendEncoderIndex = 0x10,
  SendAll = 0x14,
  SetReceiveTimeout = 0x1E,  // value [ms], 0 = off
  EnablePositionRolloverError = 0x1F,
};
const char* command_code_name(CommandCode code);  // "enable system", ...; "unknown" otherwise

enum class ErrorCode : std::uint8_t {
  None = 0,
  Encoder1 = 1,
  ReceiveTimeout = 2,
  CriticalTemperature = 3,
  PositionConverter = 4,
  PositionRollover = 5,
  Encoder2 = 6,
  Other = 7,
};
const char* error_code_text(ErrorCode code);  // "CAN receive timeout", ...

// --- Q24 -----------------------------------------------------------------------------------
inline constexpr double kQ24Scale = 16777216.0;  // 2^24
enum class Q24Status { Ok, Saturated, NotANumber };
struct Q24 {
  std::int32_t raw = 0;
  Q24Status status = Q24Status::Ok;
};
Q24 to_q24(double value);
double from_q24(std::int32_t raw);

// --- Unit conversions at the boundary --------------------------------------------------------
inline constexpr double kPi = 3.14159265358979323846;
inline constexpr double kRadPerRev = 2.0 * kPi;
inline constexpr double kRadPerSecondPerKrpm = 1000.0 * 2.0 * kPi / 60.0;

// --- Messages --------------------------------------------------------------------------------
struct Command {
  CommandCode code = CommandCode::EnableSystem;
  std::uint32_t value = 0;
};

struct Status {
  bool system_enabled = false;
  std::array<bool, 2> motor_enabled{};
  std::array<bool, 2> motor_ready{};
  ErrorCode error = ErrorCode::None;
};
std::uint8_t encode_status_byte(const Status& status);
Status decode_status_byte(std::uint8_t byte);

enum class BoardMessageType { Status, Current, Position, Velocity, Adc, EncoderIndex };
const char* board_message_name(BoardMessageType type);

// A decoded board -> PC frame. `values` in SI: A, rad, rad/s, V, rad (unused for Status).
struct BoardMessage {
  BoardMessageType type = BoardMessageType::Status;
  Status status;
  std::array<double, 2> values{};
};

// A decoded PC -> board frame (what the simulated board reads).
struct HostMessage {
  enum class Type { Command, CurrentReference } type = Type::Command;
  Command command;
  std::array<double, 2> current{};  // [A] for CurrentReference
};

enum class DecodeResult {
  Ok,
  NotForUs,   // an id of neither direction of this board (another device on the bus)
  Malformed,  // one of our ids with a wrong size, extended id, RTR, FD or an error frame
};

// --- Encoders --------------------------------------------------------------------------------
Frame encode_command(const Command& command, std::uint32_t id_offset = 0);
// False (frame untouched) if either current is NaN; values beyond the Q24 range saturate.
bool encode_current_reference(double current_motor1, double current_motor2, Frame& frame,
                              std::uint32_t id_offset = 0);
Frame encode_status(const Status& status, std::uint32_t id_offset = 0);
// Feedback frames from SI values (type != Status). False if a value is NaN.
bool encode_feedback(BoardMessageType type, double motor1, double motor2, Frame& frame,
                     std::uint32_t id_offset = 0);

// --- Decoders --------------------------------------------------------------------------------
DecodeResult decode_board_message(const Frame& frame, BoardMessage& out,
                                  std::uint32_t id_offset = 0);
DecodeResult decode_host_message(const Frame& frame, HostMessage& out, std::uint32_t id_offset = 0);

}  // namespace odri

// --- Host side of one board ------------------------------------------------------------------
struct OdriMasterConfig {
  std::uint32_t id_offset = 0;           // odri::board_id_offset(k) for board k
  double ready_timeout = 3.0;            // [s] start() -> both motors ready (status comes at 1 Hz)
  double feedback_timeout = 0.02;        // [s] watchdog: no position frame for longer -> fault
  int board_receive_timeout_ms = 0;      // sent with 0x1E at start; 0 leaves the board's check off
  bool position_rollover_error = false;  // sent with 0x1F at start
  double current_limit = 10.0;           // [A] |reference| clamp on the host side
  // Throws trajcal::Error naming the field.
  void validate() const;
};

enum class OdriMasterState { Idle, Starting, Running, Stopped, Fault };
const char* odri_master_state_name(OdriMasterState state);

enum class OdriFault {
  None,
  ReadyTimeout,     // start: both motors not ready in time
  FeedbackTimeout,  // watchdog
  BoardError,       // status error code != 0
  SystemDisabled,   // the board reports the system disabled while we run
  InvalidCommand,   // NaN current reference
};
const char* odri_fault_name(OdriFault fault);

struct OdriFeedback {
  std::array<double, 2> current{};   // [A]
  std::array<double, 2> position{};  // [rad], unwrapped across the Q24 +-128 rev rollover
  std::array<double, 2> velocity{};  // [rad/s]
  std::array<double, 2> adc{};       // [V]
  odri::Status status;
  long position_frames = 0, status_frames = 0;
};

struct OdriMasterCounters {
  long frames_received = 0;
  long not_for_us = 0;  // other ids (ignored)
  long malformed = 0;   // our ids with a bad layout (ignored)
  long frames_queued = 0;
  long outgoing_overflows = 0;  // frames dropped because poll_outgoing was not called
};

// Frame-by-frame host logic: feed received frames with on_frame, call update(t) once per
// cycle (t in seconds, monotonic), then take the frames to send with poll_outgoing. `exchange`
// does the three against a Transport. Allocation-free after construction.
class OdriMaster {
 public:
  explicit OdriMaster(OdriMasterConfig config = {});

  // Queues the start sequence (enable system, zero current, send all, [receive timeout],
  // [rollover error], enable motor 1 and 2) and waits in Starting until a status reports the
  // system enabled and both motors ready; fails with ReadyTimeout after ready_timeout.
  void start(double t);
  // Queues disable system + zero current; state Stopped (a Fault stays Fault).
  void stop();
  // [A]; clamped to +-current_limit. NaN: refused (false), the master faults and stops.
  bool set_current_reference(double motor1, double motor2);

  void on_frame(const Frame& frame);
  void update(double t);
  int poll_outgoing(Frame* out, int max_frames);
  // Receives every pending frame (timeout 0), update(t), sends every queued frame.
  void exchange(Transport& transport, double t);

  OdriMasterState state() const { return state_; }
  OdriFault fault() const { return fault_; }
  const std::string& fault_reason() const { return fault_reason_; }  // empty without a fault
  const OdriFeedback& feedback() const { return feedback_; }
  const OdriMasterCounters& counters() const { return counters_; }
  const OdriMasterConfig& config() const { return config_; }

 private:
  void queue(const Frame& frame);
  void queue_command(odri::CommandCode code, std::uint32_t value);
  void queue_current(double motor1, double motor2);
  void enter_fault(OdriFault fault, const std::string& reason);
  std::string where() const;  // "odri board K", for fault reasons

  OdriMasterConfig config_;
  OdriMasterState state_ = OdriMasterState::Idle;
  OdriFault fault_ = OdriFault::None;
  std::string fault_reason_;
  OdriFeedback feedback_;
  OdriMasterCounters counters_;
  std::array<double, 2> reference_{};
  double start_time_ = 0.0;
  double last_position_time_ = 0.0;
  bool position_since_update_ = false;
  bool status_since_update_ = false;
  bool have_position_ = false;
  std::array<double, 2> last_wrapped_revs_{};
  std::array<double, 2> unwrapped_revs_{};

  static constexpr int kQueueCapacity = 32;
  std::array<Frame, kQueueCapacity> outgoing_{};
  int outgoing_head_ = 0, outgoing_count_ = 0;
};

}  // namespace trajcal::can
