#pragma once
// Simulator runs (planners/pcr_sim.hpp) written as PCR log directories (problems/pcr_logs.hpp):
// the motor stream from the run's log (100 Hz by default), and a tracker stream sampled from
// the simulated end effector at the thesis's Aurora logging rate (5 Hz) with its own noise and
// dropouts. Used to make calibration data with known parameters (tests, examples/pcr_logs).
//
// The motor readings can be transformed on the way out, logged = scale_i q_i + offset_i (and
// scale_i qdot_i): the simulated robot then looks, to the log's reader, like one whose motor
// i reads offset_i at straight arm and whose effective tendon ratio (ℓt / r_m)_i is scale_i
// times the simulator model's (calibration/tendon_calibration.hpp: ratio_i = scale_i,
// zero_offset_i = offset_i; the plant's tendon dead-band keeps its width in tendon metres).
#include <cstdint>
#include <string>
#include <vector>

#include "planners/pcr_sim.hpp"
#include "problems/pcr_logs.hpp"

namespace trajcal {

struct PcrLogExportOptions {
  double tracker_rate = 5.0;         // tracker samples per second [Hz]
  double tracker_phase = 0.013;      // first tracker sample after a run's first motor sample [s]
  double tracker_noise = 0.0005;     // standard deviation per axis [m]
  double dropout_probability = 0.0;  // a tracker sample is logged invalid with this probability
  std::uint64_t seed = 1;            // tracker noise and dropouts
  PcrArmVector motor_scale;          // per motor; empty = 1
  PcrArmVector motor_offset;         // per motor [rad]; empty = 0
  double run_gap = 1.0;              // pause between consecutive runs on the log's clock [s]
  bool include_velocity = true, include_current = true, include_setpoints = true;
};

// The runs one after the other on one clock (run k + 1 starts run_gap after run k's last
// sample). Throws trajcal::Error for bad options, runs without log samples or with different
// motor counts.
PcrLog pcr_log_from_runs(const std::vector<PcrTrackResult>& runs,
                         const PcrLogExportOptions& options = {});
// pcr_log_from_runs + write_pcr_log (temporary files renamed).
PcrLog export_pcr_log(const std::vector<PcrTrackResult>& runs, const std::string& directory,
                      const PcrLogExportOptions& options = {});

}  // namespace trajcal
