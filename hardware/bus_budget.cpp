#include "hardware/bus_budget.hpp"

#include <cmath>
#include <cstdio>

#include "hardware/can_frame.hpp"
#include "problems/error.hpp"

namespace trajcal::can {

const char* bus_budget_verdict_name(BusBudget::Verdict verdict) {
  switch (verdict) {
    case BusBudget::Verdict::Ok: return "ok";
    case BusBudget::Verdict::Warn: return "warn";
    case BusBudget::Verdict::Refuse: return "refuse";
  }
  return "?";
}

BusBudget compute_bus_budget(const BusBudgetInput& in) {
  if (in.nodes < 1 || in.nodes > 127)
    throw Error("bus budget: nodes must be 1..127, got " + std::to_string(in.nodes));
  if (in.bitrate <= 0) throw Error("bus budget: bit rate must be > 0");
  if (!(in.cycle_rate > 0) || !std::isfinite(in.cycle_rate))
    throw Error("bus budget: cycle rate must be > 0");
  if (!(in.warn_load > 0) || !(in.refuse_load >= in.warn_load))
    throw Error("bus budget: thresholds must satisfy 0 < warn_load <= refuse_load");
  const auto frame = [&](int size) {
    Frame f;
    f.id = in.extended_ids ? 0x1FFFFFFFu : 0x7FFu;
    f.extended = in.extended_ids;
    f.size = static_cast<std::uint8_t>(size);
    return f;
  };
  BusBudget b;
  b.cycle_period_s = 1.0 / in.cycle_rate;
  const double heartbeats =
      in.heartbeat_period > 0 ? in.nodes * b.cycle_period_s / in.heartbeat_period : 0.0;
  b.tpdo2_bytes = in.torque_feedback ? 8 : 4;
  b.frames_per_cycle_tx = in.nodes + 1.0;
  b.frames_per_cycle_rx = 2.0 * in.nodes + heartbeats;
  b.bits_per_cycle = in.nodes * frame_bits(frame(6), true)                // RPDO1
                     + frame_bits(frame(0), true)                         // SYNC
                     + in.nodes * frame_bits(frame(6), true)              // TPDO1
                     + in.nodes * frame_bits(frame(b.tpdo2_bytes), true)  // TPDO2
                     + heartbeats * frame_bits(frame(1), true);
  b.bus_time_per_cycle_s = in.nodes * (frame_time_s(frame(6), in.bitrate) * 2 +
                                       frame_time_s(frame(b.tpdo2_bytes), in.bitrate)) +
                           frame_time_s(frame(0), in.bitrate) +
                           heartbeats * frame_time_s(frame(1), in.bitrate);
  b.load = b.bus_time_per_cycle_s / b.cycle_period_s;
  b.verdict = b.load > in.refuse_load ? BusBudget::Verdict::Refuse
              : b.load > in.warn_load ? BusBudget::Verdict::Warn
                                      : BusBudget::Verdict::Ok;
  char text[256];
  std::snprintf(text, sizeof text,
                "bus load %.1f %% (%d nodes at %d bit/s, %.0f Hz, TPDO2 %d bytes%s: %.1f + %.1f "
                "frames, %.0f bits per %.3g ms cycle): %s",
                100.0 * b.load, in.nodes, in.bitrate, in.cycle_rate, b.tpdo2_bytes,
                in.torque_feedback ? " with torque feedback" : "", b.frames_per_cycle_tx,
                b.frames_per_cycle_rx, b.bits_per_cycle, 1e3 * b.cycle_period_s,
                b.verdict == BusBudget::Verdict::Ok     ? "ok"
                : b.verdict == BusBudget::Verdict::Warn ? "warning: above 70 %, little headroom"
                                                        : "refused: above 90 %, the cycle cannot "
                                                          "be kept");
  b.message = text;
  return b;
}

}  // namespace trajcal::can
