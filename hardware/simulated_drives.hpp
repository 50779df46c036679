#pragma once
// Simulated drives that speak exactly the protocols of hardware/odri_protocol.hpp and
// hardware/cia402.hpp, so the masters, the executor and the fault tests run without hardware.
//
// Both take frames with on_frame(frame) (every frame on the bus: they ignore the ones that are
// not theirs and count the malformed ones) and advance with step(t, dt, sink), which integrates
// the drive's own loop and the motor + gearbox + load dynamics over [t, t + dt] and emits the
// feedback frames due in that interval into `sink`. Time is simulated time only; everything is
// deterministic (no random element, hence no seed) and allocation-free per step (the frames
// handed to the sink are the only output). SDO replies and EMCY go out in the step after the
// request / event, before that step's TPDOs (their ids win arbitration on a real bus).
//
// Mechanics: problems/pcr_motor.hpp's PcrMotorPlant (ideal current loop saturated at
// +-current_limit, torque k_t i, rotor inertia, viscous + Coulomb friction, gearbox G, encoder
// quantisation). The load inertia J_load at the gearbox output enters as J_rotor + J_load / G^2
// at the motor; a constant load torque at the output (gravity, a spring preload) is optional,
// and SimulatedOdriBoard also takes a held per-motor load (set_load_torque: the PCR's tendon
// tension, updated every step by hardware/simulated_pcr.hpp).
//
// SimulatedOdriBoard (one micro-driver, two motors): the current reference is applied while the
// system and the motor are enabled; a motor becomes ready `ready_delay` after it is enabled
// (the encoder index search of the real board). Feedback frames (0x020/0x030/0x040/0x050/0x060)
// go out every `feedback_period` once enabled by the send commands (0x0C..0x10, 0x14 = all) and
// while the system is enabled; the status (0x010) goes out every `status_period` from power-up.
// With a receive timeout set (0x1E, ms), no frame from the host for longer latches
// ErrorCode::ReceiveTimeout: currents to zero, motors disabled, the error in the status. With
// 0x1F set, |position| >= 128 rev latches PositionRollover; otherwise the position wraps like
// Q24 does. Disabling the system (0x01 value 0) clears a latched error (our choice: the real
// board needs a reset).
//
// SimulatedCia402Drive (one CANopen node, see the header of cia402.hpp for the fixed PDO
// mapping): NMT state (boot-up message after power-up and after reset node / reset comm), SDO
// server for 0x1017, 0x1600/0x1A00/0x1A01 (only the fixed mapping is accepted; TPDO2 with 1
// entry — velocity, the power-on default — or 3 — velocity, current, torque), 0x603F, 0x6040,
// 0x6041, 0x6060, 0x6061, 0x6064, 0x6065, 0x606C, 0x6075 (rated current, mA), 0x6076 (rated
// torque = k_t x rated current, mN m), 0x6077 / 0x6078 (torque / current actual, per mille),
// 0x607A, 0x6091:01/02 (gear ratio as motor / shaft revolutions: G/1 for an integer G, else
// round(1000 G)/1000); unknown object -> abort 0x06020000,
// unknown sub-index -> 0x06090011, write to a read-only object -> 0x06010002, wrong size ->
// 0x06070010. The CiA 402 power state machine follows the controlword (RPDO1 or SDO). On SYNC
// (NMT operational): the TPDOs of the state at the SYNC go out, and the last RPDO target becomes
// the end point of the set-point of the drive's loop, interpolated linearly from the previous
// target over one sync_period (CSP: position P + velocity feed-forward, velocity PI, current ->
// torque) that runs at `loop_period`; without SYNCs the set-point holds. Mode 0 (none) holds
// position. Following error: |set-point - position| > window (0x6065, counts; 0xFFFFFFFF =
// off) on a SYNC -> fault 0x8611 (statusword bit 13). Quick stop decelerates at
// quick_stop_deceleration and holds in Quick stop active (quick stop option code 6). Fault reaction
// decelerates the same way, then Fault. Fault injection for tests: enter fault at a time, stop
// answering (every output dropped) from a time, deliver the TPDOs k SYNC cycles late.
//
// External torque (a collision, a push, an arm's gravity and coupling): a joint-side torque
// tau_e [N m] that the ENVIRONMENT applies at the gearbox output (positive accelerates positive
// rotation: the sign of solvers/momentum_observer.hpp), scheduled as steps
// (apply_external_torque) and/or held from the host (set_external_torque_input). It enters the
// mechanics as load_torque - tau_e at the output, evaluated at every loop substep, so the
// drive's own loop reacts as a real one does: the following error grows, the PI integrator
// winds up, the current rises (up to the current limit). The TPDO2 current / torque actual are
// the mean motor current (and k_t times it) over the SYNC period before the SYNC, in per mille
// of the rated current / torque (what a drive with a torque-actual filter of one cycle reports).
// With holding_brake, a joint that is not driven (not Operation enabled, Quick stop active or
// Fault reaction active) is held at rest by its brake: external torques do not move it.
#include <array>
#include <cstdint>

#include "hardware/can_frame.hpp"
#include "hardware/cia402.hpp"
#include "hardware/odri_protocol.hpp"
#include "problems/pcr_motor.hpp"

namespace trajcal::can {

// Where the simulated drives put the frames they send.
class FrameSink {
 public:
  virtual ~FrameSink() = default;
  virtual void emit(const Frame& frame) = 0;
};

struct SimulatedDriveCounters {
  long frames_seen = 0;    // every frame given to on_frame
  long frames_for_us = 0;  // addressed to this drive and well-formed
  long malformed = 0;      // our ids with a bad layout (ignored)
  long unknown = 0;        // well-formed frames on our ids with unknown content (ignored)
  long frames_sent = 0;
};

// --- ODRI ------------------------------------------------------------------------------------
struct SimulatedOdriBoardConfig {
  std::uint32_t id_offset = 0;
  PcrMotorParameters motor;               // both motors
  double load_inertia = 0.0;              // [kg m^2] at the gearbox output, per motor
  double load_torque = 0.0;               // [N m] at the gearbox output, opposing positive rotation
                                          // (both motors; set_load_torque adds a per-motor input)
  std::array<double, 2> initial_angle{};  // motor angles [rad]
  double ready_delay = 0.05;              // [s] enable motor -> ready
  double feedback_period = 1e-3;          // [s] 1 kHz
  double status_period = 1.0;             // [s] 1 Hz
  std::array<double, 2> adc_volts{};      // what the ADC frame reports
  // Throws trajcal::Error naming the field.
  void validate() const;
};

class SimulatedOdriBoard {
 public:
  explicit SimulatedOdriBoard(SimulatedOdriBoardConfig config = {});

  void on_frame(const Frame& frame);
  void step(double t, double dt, FrameSink& sink);

  // A held load on motor m (0 or 1) from the next step on: the torque [N m] at the gearbox
  // output (the spindle: the tendon tension times the spindle radius for the PCR), positive when
  // it opposes positive motor rotation (PcrMotorPlant::step's load_torque_at_spindle), added to
  // config.load_torque. It reaches the motor as torque / (G eta); at rest the board's current
  // settles where k_t i balances it. Throws trajcal::Error for m not 0 / 1 or a non-finite
  // torque; allocation-free.
  void set_load_torque(int motor, double torque);
  double load_torque(int motor) const { return config_.load_torque + load_input_[motor]; }

  // Test hooks: latch an error (as the firmware would), or silence all output from time t.
  void inject_error(odri::ErrorCode error) { latch_error(error); }
  void drop_output_from(double t) { drop_from_ = t; }

  const odri::Status& status() const { return status_; }
  const PcrMotorPlant& motor(int m) const { return plants_[m]; }
  std::array<double, 2> current_reference() const { return reference_; }
  int receive_timeout_ms() const { return receive_timeout_ms_; }
  const SimulatedDriveCounters& counters() const { return counters_; }

 private:
  void handle_command(const odri::Command& command);
  void latch_error(odri::ErrorCode error);
  void emit(FrameSink& sink, const Frame& frame, double t);

  SimulatedOdriBoardConfig config_;
  std::array<PcrMotorPlant, 2> plants_;
  odri::Status status_;
  std::array<double, 2> reference_{};
  std::array<double, 2> load_input_{};  // set_load_torque [N m] at the spindle
  std::array<double, 2> enabled_since_{};
  std::array<bool, 2> enable_pending_{};
  std::array<double, 2> index_revs_{};  // last encoder index crossed [rev]
  bool send_current_ = false, send_position_ = false, send_velocity_ = false;
  bool send_adc_ = false, send_index_ = false;
  bool rollover_error_ = false;
  int receive_timeout_ms_ = 0;
  bool received_since_step_ = false;
  double last_receive_time_ = 0.0;
  double next_feedback_ = 0.0, next_status_ = 0.0;
  double drop_from_ = 1e300;
  bool started_ = false;
  SimulatedDriveCounters counters_;
};

// --- CiA 402 ---------------------------------------------------------------------------------
struct SimulatedCia402DriveConfig {
  int node_id = 1;
  double counts_per_radian = 1048576.0 / (2.0 * 3.14159265358979323846);  // 2^20 / rev, joint
  PcrMotorParameters motor;    // k_t, rotor inertia, friction, gear ratio, current limit, encoder
  double load_inertia = 0.05;  // [kg m^2] at the gearbox output
  double load_torque = 0.0;    // [N m] at the gearbox output
  double initial_position = 0.0;  // joint [rad]
  double loop_period = 2.5e-4;    // [s] the drive's own loop (4 kHz)
  double position_gain = 150.0;   // [1/s] joint velocity command per position error
  double velocity_bandwidth = 2.0 * 3.14159265358979323846 * 150.0;  // [rad/s] of the PI
  double sync_period = 1e-3;              // [s] expected SYNC period (velocity feed-forward)
  double quick_stop_deceleration = 20.0;  // [rad/s^2] joint side
  double boot_time = 0.0;                 // [s] from power-up / reset to the boot-up message
  double rated_current = 5.0;             // [A] motor rated current (0x6075)
  bool holding_brake = false;             // see the header
  // Throws trajcal::Error naming the field.
  void validate() const;
};

class SimulatedCia402Drive {
 public:
  // Defaults for an arm joint drive: k_t 0.05 N m/A, rotor 1e-5 kg m^2, G 100, 10 A.
  static PcrMotorParameters default_motor();
  explicit SimulatedCia402Drive(SimulatedCia402DriveConfig config);

  void on_frame(const Frame& frame);
  void step(double t, double dt, FrameSink& sink);

  // Fault injection (simulated time).
  void inject_fault_at(double t, std::uint16_t error_code = 0x5530);
  void drop_output_from(double t) { drop_from_ = t; }
  void delay_feedback_cycles(int cycles);  // 0..kMaxFeedbackDelay

  // External torque at the joint [N m] (see the header): a step of `torque` on [t_from,
  // t_until) of simulated time, summed with the other steps (at most kMaxExternalTorques;
  // throws trajcal::Error beyond, or for non-finite values / t_until <= t_from).
  void apply_external_torque(double t_from, double torque, double t_until = 1e300);
  void clear_external_torques() { external_count_ = 0; }
  // A torque added from now until the next call (for a host coupling joints through an arm).
  void set_external_torque_input(double torque);
  // The total external torque at simulated time t [N m].
  double external_torque(double t) const;

  static constexpr int kMaxFeedbackDelay = 15;
  static constexpr int kMaxExternalTorques = 8;

  canopen::NmtState nmt_state() const { return nmt_; }
  cia402::PowerState power_state() const { return power_; }
  std::uint16_t statusword() const;
  std::uint16_t error_code() const { return error_code_; }
  double position() const;  // joint [rad] (true, not quantised)
  double velocity() const;  // joint [rad/s]
  // The loop's present (interpolated) position set-point [rad].
  double setpoint() const { return interpolated_setpoint_counts_ / config_.counts_per_radian; }
  std::int8_t mode_of_operation() const { return mode_; }
  std::uint16_t heartbeat_period_ms() const { return heartbeat_ms_; }
  const SimulatedDriveCounters& counters() const { return counters_; }
  const PcrMotorPlant& motor() const { return plant_; }
  double rated_torque() const;  // [N m] motor side, k_t x rated_current
  // Mean motor current over the SYNC period before the last SYNC [A] (what TPDO2 reports).
  double reported_current() const { return reported_current_; }
  bool brake_engaged() const { return brake_engaged_; }

 private:
  void reset_communication();
  void reset_application();
  void handle_sdo(const Frame& frame);
  void apply_controlword(std::uint16_t controlword);
  void enter_fault(std::uint16_t error_code);
  void queue_reply(const Frame& frame);
  void sdo_abort(std::uint16_t index, std::uint8_t sub, std::uint32_t code);
  void emit(FrameSink& sink, const Frame& frame, double t);
  void run_loop(double dt);
  std::int32_t position_counts() const;
  std::int32_t velocity_counts() const;
  cia402::Tpdo2 tpdo2() const;

  SimulatedCia402DriveConfig config_;
  PcrMotorPlant plant_;
  canopen::NmtState nmt_ = canopen::NmtState::Initialising;
  cia402::PowerState power_ = cia402::PowerState::NotReadyToSwitchOn;
  std::uint16_t controlword_ = 0;
  std::uint16_t error_code_ = 0;
  std::int8_t mode_ = 0;
  std::uint16_t heartbeat_ms_ = 0;
  std::uint32_t following_window_ = 0xFFFFFFFFu;
  std::array<std::uint8_t, 3> mapping_count_{};  // 0x1600, 0x1A00, 0x1A01 sub 0
  std::int32_t target_counts_ = 0;               // last RPDO / SDO target
  double setpoint_counts_ = 0.0;                 // latched on SYNC
  double previous_setpoint_counts_ = 0.0;
  double interpolated_setpoint_counts_ = 0.0;
  double sync_time_ = 0.0;  // [s] of the last SYNC
  bool following_error_ = false;
  double velocity_integral_ = 0.0;  // [A]
  double stop_velocity_ = 0.0;      // joint [rad/s] ramp during quick stop / fault reaction
  bool stop_holding_ = false;       // the ramp reached standstill: hold hold_position_
  double hold_position_ = 0.0;      // joint [rad]
  bool sync_pending_ = false;
  bool boot_pending_ = false;
  double boot_at_ = 0.0;
  double next_heartbeat_ = 0.0;
  double time_ = 0.0;
  double inject_fault_time_ = 1e300;
  std::uint16_t inject_fault_code_ = 0;
  double drop_from_ = 1e300;
  int feedback_delay_ = 0;
  struct ExternalTorque {
    double from = 0.0, until = 0.0, torque = 0.0;
  };
  std::array<ExternalTorque, kMaxExternalTorques> external_{};
  int external_count_ = 0;
  double external_input_ = 0.0;    // [N m] from set_external_torque_input
  double current_integral_ = 0.0;  // [A s] since the last SYNC
  double current_time_ = 0.0;      // [s] since the last SYNC
  double reported_current_ = 0.0;  // [A] mean over the last SYNC period
  bool brake_engaged_ = false;
  // TPDO1 + TPDO2 of the last kMaxFeedbackDelay + 1 SYNCs (ring)
  std::array<std::array<Frame, 2>, kMaxFeedbackDelay + 1> tpdo_history_{};
  int tpdo_written_ = 0;
  static constexpr int kReplyCapacity = 16;
  std::array<Frame, kReplyCapacity> replies_{};
  int reply_count_ = 0;
  SimulatedDriveCounters counters_;
};

}  // namespace trajcal::can
