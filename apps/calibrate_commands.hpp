#pragma once
// The subcommands of `trajcal calibrate`: each adds itself under the `calibrate` command and
// returns its subcommand with the function that runs it.
#include <CLI/CLI.hpp>
#include <utility>

#include "apps/commands.hpp"

namespace trajcal::cli {

std::pair<CLI::App*, Runner> add_calibrate_arm(CLI::App& calibrate);
std::pair<CLI::App*, Runner> add_calibrate_tendons(CLI::App& calibrate);

}  // namespace trajcal::cli
