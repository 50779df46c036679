// trajcal: command-line front end. Thin by design: parse, call the libraries, print.
#include <iostream>
#include <utility>
#include <vector>

#include "apps/cli_common.hpp"
#include "apps/commands.hpp"
#include "problems/error.hpp"

int main(int argc, char** argv) {
  using namespace trajcal::cli;
  CLI::App app{"trajcal: robot kinematics, trajectories and calibration as optimization problems"};
  app.set_version_flag("--version", "trajcal 0.1.0");
  app.require_subcommand(1);
  app.footer("Run 'trajcal COMMAND --help' for the options of a command.");
  std::vector<std::pair<CLI::App*, Runner>> runners;  // in registration order
  for (auto reg :
       {register_info, register_fk, register_ik, register_ik_bench, register_traj, register_mbm,
        register_plan, register_batch, register_srdf, register_pcr, register_calibrate,
        register_learn_fk, register_observe, register_execute, register_robots}) {
    Runner run = reg(app);
    runners.emplace_back(app.get_subcommands({}).back(), run);
  }
  if (argc > 1 && argv[1][0] != '-') {
    std::string known;
    bool found = false;
    for (const auto& [cmd, run] : runners) {
      found = found || cmd->get_name() == argv[1];
      known += " " + cmd->get_name();
    }
    if (!found) {
      std::cerr << "trajcal: error: unknown command '" << argv[1] << "' (commands:" << known
                << ")\n";
      return kExitBadInput;
    }
  }
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForAllHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForVersion& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    std::cerr << "trajcal: error: " << e.what() << " (see 'trajcal --help')\n";
    return kExitBadInput;
  }
  try {
    for (const auto& [cmd, run] : runners)
      if (cmd->parsed()) return run();
  } catch (const trajcal::Error& e) {
    std::cerr << "trajcal: error: " << e.what() << "\n";
    return kExitBadInput;
  } catch (const std::exception& e) {
    std::cerr << "trajcal: error: internal: " << e.what() << "\n";
    return 3;
  }
  return 0;
}
