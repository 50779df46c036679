#pragma once
// CANopen (CiA 301) and the CiA 402 drive profile as our arm joint drives use them: cyclic
// synchronous position (CSP, mode 8) driven by a SYNC at the executor's rate. Codecs for one
// node (id 1..127) and `Cia402Master`, the host side of N joints.
//
// Ids (the CiA 301 predefined connection set): NMT 0x000 (2 bytes: command, node; node 0 = all),
// SYNC 0x080 (no data), EMCY 0x080 + id (error code u16, error register u8, 5 bytes vendor),
// TPDO1 0x180 + id, RPDO1 0x200 + id, TPDO2 0x280 + id, SDO response 0x580 + id, SDO request
// 0x600 + id, heartbeat 0x700 + id (1 byte NMT state; 0x00 = boot-up). All values little-endian.
//
// SDO: expedited transfers only (<= 4 bytes: initiate download 0x23/0x27/0x2B/0x2F by size,
// upload request 0x40, replies 0x60 / 0x43..0x4F, abort 0x80 + u32 code); segmented and block
// transfers are answered with abort 0x05040001 by the simulated drive.
//
// PDO mapping (fixed, ours; written by SDO at bring-up and the only one the simulated drive
// accepts — transmission type synchronous, every SYNC):
//   RPDO1 0x200 + id, 6 bytes: controlword 0x6040 u16, target position 0x607A i32
//         (0x1600: 0x60400010, 0x607A0020)
//   TPDO1 0x180 + id, 6 bytes: statusword 0x6041 u16, position actual 0x6064 i32
//         (0x1A00: 0x60410010, 0x60640020)
//   TPDO2 0x280 + id, 8 bytes: velocity actual 0x606C i32, current actual 0x6078 i16, torque
//         actual 0x6077 i16 (0x1A01: 0x606C0020, 0x60780010, 0x60770010); 4 bytes (velocity
//         only, 0x1A01 sub 0 = 1) for a joint configured without torque feedback.
// Configured as sub 0 = 0, entries, sub 0 = count (CiA 301 order).
//
// Torque feedback (Cia402JointConfig::torque_feedback, on by default): current actual 0x6078 is
// in per mille of the motor rated current 0x6075 (u32, mA), torque actual 0x6077 in per mille of
// the motor rated torque 0x6076 (u32, mN m), both MOTOR side; the master reads 0x6075, 0x6076
// and the gear ratio 0x6091 (sub 1 motor revolutions, sub 2 shaft revolutions; skipped when the
// joint config gives gear_ratio) at bring-up and converts at the PDO boundary: current [A],
// motor torque [N m], joint torque = motor torque x gear ratio [N m] (gearbox losses are not
// modelled; a drive's torque actual is its k_t times its measured current).
//
// The power state machine is decoded from the statusword with the standard masks (0x4F / 0x6F)
// and driven by the controlword commands of CiA 402 (shutdown 0x06, switch on 0x07, enable
// operation 0x0F, disable voltage 0x00, quick stop 0x02, fault reset = rising edge of bit 7).
//
// Units: the drives speak counts (position) and counts/s (velocity) of the joint (gearbox
// output); each joint has a counts-per-radian factor applied only at the PDO boundary. Inside,
// SI (rad, rad/s, s).
#include <array>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "hardware/can_frame.hpp"
#include "hardware/can_transport.hpp"

namespace trajcal::can {

namespace canopen {

inline constexpr std::uint32_t kNmtId = 0x000;
inline constexpr std::uint32_t kSyncId = 0x080;
inline constexpr std::uint32_t kEmcyBase = 0x080;
inline constexpr std::uint32_t kTpdo1Base = 0x180;
inline constexpr std::uint32_t kRpdo1Base = 0x200;
inline constexpr std::uint32_t kTpdo2Base = 0x280;
inline constexpr std::uint32_t kSdoResponseBase = 0x580;
inline constexpr std::uint32_t kSdoRequestBase = 0x600;
inline constexpr std::uint32_t kHeartbeatBase = 0x700;

// Throws trajcal::Error unless 1 <= node_id <= 127.
void check_node_id(int node_id);

enum class NmtCommand : std::uint8_t {
  Start = 0x01,
  Stop = 0x02,
  EnterPreOperational = 0x80,
  ResetNode = 0x81,
  ResetCommunication = 0x82,
};
enum class NmtState : std::uint8_t {
  Initialising = 0x00,  // as a heartbeat byte: the boot-up message
  Stopped = 0x04,
  Operational = 0x05,
  PreOperational = 0x7F,
};
const char* nmt_state_name(NmtState state);

enum class DecodeResult {
  Ok,
  NotForUs,     // another id / node
  Malformed,    // our id with a wrong size, extended id, RTR, FD or an error frame
  Unsupported,  // well-formed but not a service we implement (e.g. a segmented SDO)
};

Frame encode_nmt(NmtCommand command, int node_id);  // node_id 0 = all nodes
// `node_id`: the node that decodes (the command is for it when the frame's node is it or 0).
DecodeResult decode_nmt(const Frame& frame, int node_id, NmtCommand& command);

Frame encode_sync();
bool is_sync(const Frame& frame);

Frame encode_heartbeat(int node_id, NmtState state);
DecodeResult decode_heartbeat(const Frame& frame, int node_id, NmtState& state);

struct Emergency {
  std::uint16_t error_code = 0;
  std::uint8_t error_register = 0;
};
Frame encode_emergency(int node_id, const Emergency& emergency);
DecodeResult decode_emergency(const Frame& frame, int node_id, Emergency& emergency);
// "following error", "device hardware", ... (by exact code, else by class).
const char* emergency_code_text(std::uint16_t error_code);

// --- SDO (expedited) -------------------------------------------------------------------------
struct SdoRequest {
  enum class Kind { Download, Upload } kind = Kind::Upload;
  std::uint16_t index = 0;
  std::uint8_t subindex = 0;
  std::uint32_t value = 0;  // Download
  std::uint8_t size = 4;    // Download: 1, 2, 3 or 4 bytes
};
struct SdoResponse {
  enum class Kind { DownloadAck, UploadData, Abort } kind = Kind::DownloadAck;
  std::uint16_t index = 0;
  std::uint8_t subindex = 0;
  std::uint32_t value = 0;       // UploadData
  std::uint8_t size = 4;         // UploadData: 1..4 (4 when the server does not say)
  std::uint32_t abort_code = 0;  // Abort
};

Frame encode_sdo_request(int node_id, const SdoRequest& request);
DecodeResult decode_sdo_request(const Frame& frame, int node_id, SdoRequest& request);
Frame encode_sdo_response(int node_id, const SdoResponse& response);
DecodeResult decode_sdo_response(const Frame& frame, int node_id, SdoResponse& response);

namespace sdo_abort {
inline constexpr std::uint32_t kCommandSpecifierInvalid = 0x05040001;
inline constexpr std::uint32_t kUnsupportedAccess = 0x06010000;
inline constexpr std::uint32_t kWriteOnly = 0x06010001;
inline constexpr std::uint32_t kReadOnly = 0x06010002;
inline constexpr std::uint32_t kObjectDoesNotExist = 0x06020000;
inline constexpr std::uint32_t kCannotBeMapped = 0x06040041;
inline constexpr std::uint32_t kMappingTooLong = 0x06040042;
inline constexpr std::uint32_t kLengthMismatch = 0x06070010;
inline constexpr std::uint32_t kSubindexDoesNotExist = 0x06090011;
inline constexpr std::uint32_t kInvalidValue = 0x06090030;
inline constexpr std::uint32_t kDeviceState = 0x08000022;
}  // namespace sdo_abort
// The CiA 301 text of an abort code ("object does not exist in the object dictionary"), or
// "unknown abort code".
const char* sdo_abort_text(std::uint32_t code);

}  // namespace canopen

namespace cia402 {

inline constexpr std::uint16_t kErrorCode = 0x603F;
inline constexpr std::uint16_t kControlword = 0x6040;
inline constexpr std::uint16_t kStatusword = 0x6041;
inline constexpr std::uint16_t kModesOfOperation = 0x6060;
inline constexpr std::uint16_t kModesOfOperationDisplay = 0x6061;
inline constexpr std::uint16_t kPositionActual = 0x6064;
inline constexpr std::uint16_t kFollowingErrorWindow = 0x6065;
inline constexpr std::uint16_t kVelocityActual = 0x606C;
inline constexpr std::uint16_t kTargetPosition = 0x607A;
inline constexpr std::uint16_t kMotorRatedCurrent = 0x6075;  // u32 [mA]
inline constexpr std::uint16_t kMotorRatedTorque = 0x6076;   // u32 [mN m]
inline constexpr std::uint16_t kTorqueActual = 0x6077;       // i16 [per mille of 0x6076]
inline constexpr std::uint16_t kCurrentActual = 0x6078;      // i16 [per mille of 0x6075]
inline constexpr std::uint16_t kGearRatio = 0x6091;          // sub 1 motor revs, sub 2 shaft revs
inline constexpr std::uint16_t kHeartbeatTime = 0x1017;      // producer heartbeat time [ms]
inline constexpr std::uint16_t kRpdo1Mapping = 0x1600;
inline constexpr std::uint16_t kTpdo1Mapping = 0x1A00;
inline constexpr std::uint16_t kTpdo2Mapping = 0x1A01;
inline constexpr std::int8_t kModeCyclicSynchronousPosition = 8;
inline constexpr std::uint32_t kFollowingErrorWindowOff = 0xFFFFFFFFu;

inline constexpr std::array<std::uint32_t, 2> kRpdo1Entries = {0x60400010, 0x607A0020};
inline constexpr std::array<std::uint32_t, 2> kTpdo1Entries = {0x60410010, 0x60640020};
// The first entry alone is the mapping without torque feedback.
inline constexpr std::array<std::uint32_t, 3> kTpdo2Entries = {0x606C0020, 0x60780010, 0x60770010};
inline constexpr int kTpdo2VelocityOnlyEntries = 1;

namespace controlword {
inline constexpr std::uint16_t kDisableVoltage = 0x0000;
inline constexpr std::uint16_t kQuickStop = 0x0002;
inline constexpr std::uint16_t kShutdown = 0x0006;
inline constexpr std::uint16_t kSwitchOn = 0x0007;  // also "disable operation"
inline constexpr std::uint16_t kEnableOperation = 0x000F;
inline constexpr std::uint16_t kFaultReset = 0x0080;  // acts on the rising edge of bit 7
}  // namespace controlword

enum class PowerState {
  NotReadyToSwitchOn,
  SwitchOnDisabled,
  ReadyToSwitchOn,
  SwitchedOn,
  OperationEnabled,
  QuickStopActive,
  FaultReactionActive,
  Fault,
};
const char* power_state_name(PowerState state);  // "Operation enabled", ...

// The standard masks: 0x4F for Not ready / Switch on disabled / Fault reaction / Fault,
// 0x6F for the others. Patterns matching none decode as NotReadyToSwitchOn.
PowerState decode_statusword(std::uint16_t statusword);
// Bits 0..6 of the statusword in `state` (voltage enabled set from Ready to switch on on).
std::uint16_t statusword_state_bits(PowerState state);
inline constexpr std::uint16_t kStatusFollowingError = 1u << 13;
inline constexpr std::uint16_t kStatusRemote = 1u << 9;

// Which command a controlword carries (bit 7 aside), per the CiA 402 command table.
enum class ControlCommand { DisableVoltage, QuickStop, Shutdown, SwitchOn, EnableOperation };
ControlCommand decode_controlword(std::uint16_t controlword);

// Controlword that moves a drive one transition towards Operation enabled (Fault: none, the
// caller does the fault reset; QuickStopActive / FaultReactionActive: disable voltage).
std::uint16_t controlword_towards_operation(PowerState state);

struct Rpdo1 {
  std::uint16_t controlword = 0;
  std::int32_t target_position = 0;  // [counts]
};
struct Tpdo1 {
  std::uint16_t statusword = 0;
  std::int32_t position_actual = 0;  // [counts]
};
struct Tpdo2 {
  std::int32_t velocity_actual = 0;  // [counts/s]
  bool has_torque = false;           // 8-byte layout (torque feedback mapped)
  std::int16_t current_actual = 0;   // [per mille of the rated current]
  std::int16_t torque_actual = 0;    // [per mille of the rated torque]
};
Frame encode_rpdo1(int node_id, const Rpdo1& pdo);
canopen::DecodeResult decode_rpdo1(const Frame& frame, int node_id, Rpdo1& pdo);
Frame encode_tpdo1(int node_id, const Tpdo1& pdo);
canopen::DecodeResult decode_tpdo1(const Frame& frame, int node_id, Tpdo1& pdo);
// 4 bytes, or 8 with has_torque; decode accepts both sizes and sets has_torque.
Frame encode_tpdo2(int node_id, const Tpdo2& pdo);
canopen::DecodeResult decode_tpdo2(const Frame& frame, int node_id, Tpdo2& pdo);
// Per mille of a rated value, rounded and saturated to int16 (NaN -> 0).
std::int16_t per_mille(double value, double rated);

// rad -> counts, rounded and saturated to int32; NaN is the caller's to refuse.
std::int32_t radians_to_counts(double radians, double counts_per_radian);

}  // namespace cia402

// --- Host side of N joints -------------------------------------------------------------------
struct Cia402JointConfig {
  inline static constexpr double kDefaultCountsPerRadian =
      1048576.0 / (2.0 * 3.14159265358979323846);  // 2^20 counts / rev

  Cia402JointConfig(std::string name = "", int node_id = 1,
                    double counts_per_radian = kDefaultCountsPerRadian,
                    double following_error_window = 0.05)
      : name(std::move(name)),
        node_id(node_id),
        counts_per_radian(counts_per_radian),
        following_error_window(following_error_window) {}

  std::string name;  // for messages
  int node_id;
  double counts_per_radian;       // [counts / rad] at the joint (gearbox output)
  double following_error_window;  // [rad] written to 0x6065; <= 0: off
  // Map current / torque actual into TPDO2 (8 bytes) and read the rated current, rated torque
  // and (unless gear_ratio > 0) the gear ratio at bring-up; false: the 4-byte velocity TPDO2.
  bool torque_feedback = true;
  double gear_ratio = 0.0;  // motor revolutions per joint revolution; <= 0: read 0x6091
  // Drive-specific parameters (gains, limits, vendor objects), written by SDO after the PDO
  // mapping and before the mode of operation; an abort fails the bring-up with its text.
  std::vector<canopen::SdoRequest> extra_writes;
};

struct Cia402MasterConfig {
  std::vector<Cia402JointConfig> joints;
  double boot_timeout = 1.0;       // [s] NMT reset communication -> boot-up message
  double sdo_timeout = 0.05;       // [s] per SDO request
  double nmt_start_timeout = 0.5;  // [s] NMT start -> heartbeat "operational"
  double enable_timeout = 0.5;     // [s] state machine -> Operation enabled (and after a reset)
  int heartbeat_period_ms = 20;    // producer time written to 0x1017 (1..65535)
  double heartbeat_timeout = 0.1;  // [s] consumer: no heartbeat for longer -> fault
  double feedback_timeout = 0.01;  // [s] no TPDO1 for longer while enabled -> fault
  // Throws trajcal::Error naming the field (and the joint).
  void validate() const;
};

enum class Cia402MasterState {
  Idle,
  Booting,      // NMT reset communication sent, waiting for the boot-up messages
  Configuring,  // SDO writes / reads
  Starting,     // NMT start sent, waiting for heartbeats "operational"
  Enabling,     // controlwords towards Operation enabled (also after fault_reset)
  Running,      // all joints in Operation enabled, targets streamed
  QuickStop,    // quick stop commanded
  Stopped,      // disable voltage commanded
  Fault,
};
const char* cia402_master_state_name(Cia402MasterState state);

enum class Cia402Fault {
  None,
  BootTimeout,
  SdoTimeout,
  SdoAbort,
  UnexpectedValue,  // an SDO read returned something else than required
  NmtStartTimeout,
  EnableTimeout,
  DriveFault,          // a drive reports Fault / Fault reaction active
  DriveLeftOperation,  // a running drive left Operation enabled without a fault
  HeartbeatLost,
  NmtStateLost,  // a heartbeat reports a node out of operational
  FeedbackTimeout,
  InvalidTarget,  // NaN target refused
};
const char* cia402_fault_name(Cia402Fault fault);

struct Cia402JointFeedback {
  double position = 0.0;  // [rad]
  double velocity = 0.0;  // [rad/s]
  std::uint16_t statusword = 0;
  cia402::PowerState state = cia402::PowerState::NotReadyToSwitchOn;
  canopen::NmtState nmt = canopen::NmtState::Initialising;
  std::uint16_t emergency_code = 0;  // last EMCY error code (0 = none / reset)
  // Torque feedback (valid once has_torque; see the header): from the last TPDO2.
  bool has_torque = false;
  double current = 0.0;       // [A] motor current
  double motor_torque = 0.0;  // [N m] motor side
  double joint_torque = 0.0;  // [N m] motor_torque x gear_ratio
  // Read at bring-up (0 until then / without torque feedback).
  double rated_current = 0.0;  // [A]
  double rated_torque = 0.0;   // [N m]
  double gear_ratio = 0.0;
  long tpdo1_frames = 0, tpdo2_frames = 0, heartbeats = 0;
  bool booted = false;
};

struct Cia402MasterCounters {
  long frames_received = 0;
  long not_for_us = 0;
  long malformed = 0;
  long unexpected_sdo = 0;  // SDO responses that match no pending request
  long sync_sent = 0;
  long outgoing_overflows = 0;
};

// Same driving pattern as OdriMaster: on_frame for every received frame, update(t) once per
// cycle, then poll_outgoing (or exchange with a Transport). Per cycle, from Enabling on: one
// RPDO1 per joint, then one SYNC (the SYNC producer). Supervision in those states: heartbeat
// consumer, NMT state from the heartbeats, TPDO1 watchdog, drive Fault / Fault reaction in the
// statusword (with the last EMCY code in the reason). In Fault the master keeps cycling: joints
// that were enabled get quick stop (they ramp down and hold), the others disable voltage; the
// targets are frozen at the measured positions. fault_reset() brings the joints back; after a
// failed bring-up call bring_up() again. Allocation-free after construction (except when a
// fault reason is written).
class Cia402Master {
 public:
  explicit Cia402Master(Cia402MasterConfig config);

  // NMT reset communication -> SDO configuration -> NMT start -> Operation enabled, each step
  // with its timeout; targets start at the measured positions.
  void bring_up(double t);
  // [rad], one per joint; refused (false, fault InvalidTarget, quick stop) on NaN or a size
  // mismatch. Only used in Running.
  bool set_targets(const double* positions, int count);
  // Quick stop every joint (controlword 0x02); the drives decelerate and hold.
  void quick_stop();
  // Disable voltage on every joint (controlword 0x00): Switch on disabled, no torque.
  void disable();
  // From Fault / QuickStop / Stopped: fault reset (rising edge of bit 7) on the joints in Fault,
  // then the state machine back to Operation enabled with targets at the measured positions.
  void fault_reset(double t);

  void on_frame(const Frame& frame);
  void update(double t);
  int poll_outgoing(Frame* out, int max_frames);
  void exchange(Transport& transport, double t);

  Cia402MasterState state() const { return state_; }
  Cia402Fault fault() const { return fault_; }
  const std::string& fault_reason() const { return fault_reason_; }
  int joint_count() const { return static_cast<int>(joints_.size()); }
  const Cia402JointFeedback& joint(int i) const { return joints_[i].feedback; }
  // True when every joint has torque feedback mapped and its scaling read (after bring-up).
  bool torque_feedback() const;
  double target(int i) const { return joints_[i].target; }
  const Cia402MasterCounters& counters() const { return counters_; }
  // All joints in Quick stop active and below `speed` [rad/s].
  bool all_stopped(double speed = 1e-3) const;

 private:
  struct SdoStep {
    canopen::SdoRequest request;
    enum class Check {
      None,
      Equals,
      StorePosition,
      StoreRatedCurrent,
      StoreRatedTorque,
      StoreGearMotor,
      StoreGearShaft
    } check = Check::None;
    std::uint32_t expected = 0;
  };
  struct Joint {
    Cia402JointConfig config;
    Cia402JointFeedback feedback;
    std::vector<SdoStep> program;
    int step = 0;
    bool request_pending = false;
    double request_time = 0.0;
    double target = 0.0;  // [rad]
    std::uint16_t controlword = 0;
    int reset_phase = 0;  // fault reset: 0 none, 1 bit 7 low sent, 2 rising edge sent
    bool heartbeat_since_update = false, tpdo1_since_update = false;
    double last_heartbeat = 0.0, last_tpdo1 = 0.0;
    double gear_motor_revs = 0.0;  // 0x6091:01 as read
  };
  void queue(const Frame& frame);
  void enter_fault(Cia402Fault fault, const std::string& reason);
  void enter_state(Cia402MasterState state, double t);
  std::string where(const Joint& joint) const;
  void send_cyclic(double t);
  void hold_measured_positions();

  Cia402MasterConfig config_;
  std::vector<Joint> joints_;
  Cia402MasterState state_ = Cia402MasterState::Idle;
  Cia402Fault fault_ = Cia402Fault::None;
  std::string fault_reason_;
  double state_since_ = 0.0;
  bool fault_reset_requested_ = false;
  Cia402MasterCounters counters_;
  std::vector<Frame> outgoing_;  // ring, capacity fixed at construction
  int outgoing_head_ = 0, outgoing_count_ = 0;
};

}  // namespace trajcal::can
