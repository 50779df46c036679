#pragma once
// The simulated PCR on the bus: what the PCR executor's controllers act on and measure when
// `--bus sim`. SimulatedOdriBoard (hardware/simulated_drives.hpp) simulates the motor units
// alone; the robot controllers also need the end effector, so this couples them:
//   - one SimulatedOdriBoard per two arms (arm i = motor i % 2 of board i / 2, board k on the ids
//     + k * 0x100), speaking the ODRI protocol on a VirtualBus endpoint;
//   - the arms: the quasi-static Kirchhoff-rod model (solvers/pcr_rod.hpp) at the boards' motor
//     angles after the tendon dead-band (PcrMotorPlant::effective_motor_angle), with the EE's
//     friction on the table solved implicitly, as planners/pcr_sim.hpp does;
//   - the tracker (PcrTracker): the true EE plus Gaussian noise at the tracker rate (seeded,
//     deterministic), as in the simulator.
// Limitation: SimulatedOdriBoard takes a constant load torque (its config), so the tendon
// tension of the rod equilibrium does not load the simulated motors here (the simulator of
// planners/pcr_sim.hpp feeds it back). At the spindle it is a few N x 11 mm, i.e. < 1 mN m at
// the motor after G = 64, under 2 % of the 2.5 A x k_t the current loop commands, which the
// motor loops' integrators absorb.
// Fault injection (PcrSimulatedFaults): a board going silent or latching an error, bus-off,
// malformed and unknown frames, the tracker losing the EE, the EE blocked. Allocation-free per
// step.
#include <Eigen/Core>
#include <memory>
#include <random>
#include <vector>

#include "hardware/can_transport.hpp"
#include "hardware/pcr_executor.hpp"
#include "hardware/simulated_drives.hpp"
#include "hardware/virtual_bus.hpp"
#include "planners/pcr_sim.hpp"
#include "problems/pcr_model.hpp"
#include "solvers/pcr_rod.hpp"

namespace trajcal::can {

class SimulatedPcrRobot : public PcrTracker {
 public:
  // `bus` carries the host; the robot opens its own endpoint on it. Throws trajcal::Error when
  // the rod model fails at the initial motor angles.
  SimulatedPcrRobot(const PcrModel& model, const PcrSimParameters& control,
                    const PcrSimulatedBusOptions& options, VirtualBus& bus);

  // Reads the host's frames, steps the boards (motor loops' currents -> motor plants) and the
  // arms over [t, t + dt], and sends the boards' feedback frames (plus injected faults).
  void step(double t, double dt);
  // The tracker: a noisy sample of the EE every 1 / rate seconds (Missing after
  // faults.tracker_lost_from), None in between.
  PcrTrackerReading read(double t, Eigen::Vector2d& ee) override;

  const Eigen::Vector2d& ee() const { return ee_; }  // true EE [m]
  int boards() const { return static_cast<int>(boards_.size()); }
  const SimulatedOdriBoard& board(int k) const { return *boards_[k]; }
  double motor_angle(int arm) const;  // true motor angle [rad]
  long rod_failures() const { return rod_failures_; }

 private:
  struct EndpointSink : FrameSink {
    Transport* endpoint = nullptr;
    void emit(const Frame& frame) override { endpoint->send(frame); }
  };

  const PcrModel& model_;
  PcrSimParameters control_;
  PcrSimulatedBusOptions options_;
  VirtualBus& bus_;
  std::unique_ptr<Transport> endpoint_;
  EndpointSink sink_;
  std::vector<std::unique_ptr<SimulatedOdriBoard>> boards_;
  PcrRodModel rod_;
  PcrArmVector effective_;
  Eigen::Vector2d ee_ = Eigen::Vector2d::Zero();
  long rod_failures_ = 0;
  bool error_injected_ = false;
  std::mt19937_64 rng_;
  std::normal_distribution<double> normal_{0.0, 1.0};
  double next_tracker_sample_ = 0.0;
};

}  // namespace trajcal::can
