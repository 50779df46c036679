#pragma once
#include <CLI/CLI.hpp>
#include <functional>

namespace trajcal::cli {

// Each command registers its subcommand and returns the function that runs it (exit code).
using Runner = std::function<int()>;
Runner register_info(CLI::App& app);
Runner register_fk(CLI::App& app);
Runner register_robots(CLI::App& app);
Runner register_ik(CLI::App& app);
Runner register_ik_bench(CLI::App& app);
Runner register_traj(CLI::App& app);
Runner register_mbm(CLI::App& app);
Runner register_plan(CLI::App& app);
Runner register_batch(CLI::App& app);
Runner register_srdf(CLI::App& app);
Runner register_pcr(CLI::App& app);
Runner register_observe(CLI::App& app);
Runner register_calibrate(CLI::App& app);
Runner register_learn_fk(CLI::App& app);
Runner register_execute(CLI::App& app);

}  // namespace trajcal::cli
