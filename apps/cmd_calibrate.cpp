// trajcal calibrate: offline identification — `arm` (link parameters from tracker
// measurements) and `tendons` (PCR tendon parameters from motor and tracker logs).
#include "apps/calibrate_commands.hpp"
#include "apps/commands.hpp"

namespace trajcal::cli {

Runner register_calibrate(CLI::App& app) {
  CLI::App* cmd = app.add_subcommand(
      "calibrate", "offline calibration: arm link parameters, PCR tendon parameters");
  cmd->require_subcommand(1);
  const auto arm = add_calibrate_arm(*cmd);
  const auto tendons = add_calibrate_tendons(*cmd);
  return [arm, tendons] {
    if (arm.first->parsed()) return arm.second();
    if (tendons.first->parsed()) return tendons.second();
    return 0;
  };
}

}  // namespace trajcal::cli
