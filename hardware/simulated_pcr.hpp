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
// The tendon tension loads the motors as in planners/pcr_sim.hpp: each step, every motor whose
// tendon is engaged (out of the dead-band) gets the tension of the last rod equilibrium times
// the spindle radius as its load at the spindle (SimulatedOdriBoard::set_load_torque; a slack
// tendon carries none), held over the step. The tension starts at the equilibrium at the
// initial angles; while the EE is blocked (fault) it keeps its last value.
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
  // Tendon tension of the last rod equilibrium [N] (signed like the rod model's), and the load
  // it puts on the motor [N m at the spindle] in the next step (0 while the tendon is slack).
  double tendon_tension(int arm) const { return tension_[arm]; }
  double motor_load(int arm) const;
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
  PcrArmVector effective_, tension_;
  Eigen::Vector2d ee_ = Eigen::Vector2d::Zero();
  long rod_failures_ = 0;
  bool error_injected_ = false;
  std::mt19937_64 rng_;
  std::normal_distribution<double> normal_{0.0, 1.0};
  double next_tracker_sample_ = 0.0;
};

}  // namespace trajcal::can
