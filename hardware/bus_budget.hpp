#pragma once
// Bus budgeting for the CiA 402 arm path: the frames one executor cycle puts on the bus and the
// fraction of the bus time they take, with worst-case bit stuffing (can::frame_time_s).
//
// Per cycle (the fixed mapping of hardware/cia402.hpp): host -> drives one RPDO1 (6 bytes) per
// node and one SYNC (0 bytes); drives -> host TPDO1 (6 bytes) and TPDO2 per node: 8 bytes with
// torque feedback (velocity + current actual + torque actual, the master's default), 4 without.
// The torque feedback costs no extra frame, 32 data bits + their stuff bits per node and cycle
// (135 instead of 95 bits worst case): 8 joints at 250 Hz go from 69 % (ok) to 77 % (warn).
// Heartbeats (1 byte per node every heartbeat_period) are averaged into the cycle as a
// fraction of a frame. SDO traffic only happens at bring-up and is not counted.
//
// Verdict (load = bus time per cycle / cycle period):
//   Ok      load <= 70 %   (CiA / vendor practice: headroom for error frames, retransmissions
//                           after an error and the arbitration jitter of the SYNC)
//   Warn    70 % < load <= 90 %: runs, but one error frame burst can push the SYNC late
//   Refuse  load > 90 %: the cycle cannot be kept reliably (100 % is physically impossible)
#include <string>

namespace trajcal::can {

struct BusBudgetInput {
  int nodes = 1;                   // drives on the bus
  int bitrate = 1000000;           // [bit/s]
  double cycle_rate = 1000.0;      // [Hz] SYNC rate
  double heartbeat_period = 0.02;  // [s] per node, <= 0: none
  bool extended_ids = false;       // 29-bit ids (CANopen uses 11-bit)
  bool torque_feedback = true;     // TPDO2 8 bytes (velocity, current, torque) instead of 4
  double warn_load = 0.70;         // thresholds, see above
  double refuse_load = 0.90;
};

struct BusBudget {
  enum class Verdict { Ok, Warn, Refuse };
  double load = 0.0;                  // fraction of the bus time, 0..(>1)
  double frames_per_cycle_tx = 0.0;   // host -> drives (RPDO1s + SYNC)
  double frames_per_cycle_rx = 0.0;   // drives -> host (TPDO1s + TPDO2s + heartbeats)
  int tpdo2_bytes = 0;                // 8 with torque feedback, 4 without
  double bits_per_cycle = 0.0;        // worst-case stuffed
  double bus_time_per_cycle_s = 0.0;  // [s]
  double cycle_period_s = 0.0;        // [s]
  Verdict verdict = Verdict::Ok;
  std::string message;  // one line: "bus load 28.3 % (... frames, ... bits per 1 ms cycle): ok"
};
const char* bus_budget_verdict_name(BusBudget::Verdict verdict);  // "ok", "warn", "refuse"

// Throws trajcal::Error for nodes < 1, bitrate <= 0, cycle_rate <= 0 or bad thresholds.
BusBudget compute_bus_budget(const BusBudgetInput& input);

}  // namespace trajcal::can
