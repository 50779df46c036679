// trajcal srdf: generate the disabled-collision list of a robot that has no SRDF (adjacent
// links, pairs in collision in the default pose, always or never in collision over random
// samples), as an SRDF file MoveIt and trajcal both read.
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>

#include "apps/cli_common.hpp"
#include "apps/commands.hpp"
#include "planners/collision.hpp"
#include "problems/error.hpp"
#include "problems/text_files.hpp"

namespace trajcal::cli {
namespace {

struct SrdfOptions : CommonOptions {
  int samples = DisabledCollisionsParams{}.samples;
  unsigned long seed = 1;
  std::string out;
};

int run_srdf(const SrdfOptions& o) {
  const Robot robot = load_robot(o.robot);
  DisabledCollisionsParams params;
  params.samples = o.samples;
  params.rng_seed = o.seed;
  const Srdf srdf = generate_disabled_collisions(robot.model, params);
  const std::string xml = srdf_to_xml(srdf);
  std::map<std::string, int> reasons;
  for (const auto& d : srdf.disabled_collisions) ++reasons[d.reason];
  if (o.out.empty()) {
    std::cout << xml;
  } else {
    write_file_atomically(o.out, xml);
  }
  if (o.json) {
    nlohmann::json j = {{"robot", robot.name},
                        {"pairs", srdf.disabled_collisions.size()},
                        {"samples", o.samples},
                        {"reasons", reasons},
                        {"out", o.out}};
    std::cerr << j.dump() << "\n";
  } else {
    std::cerr << "srdf: " << srdf.disabled_collisions.size() << " disabled pairs (";
    bool first = true;
    for (const auto& [reason, n] : reasons) {
      std::cerr << (first ? "" : ", ") << n << " " << reason;
      first = false;
    }
    std::cerr << ") from " << o.samples << " samples"
              << (o.out.empty() ? "" : ", written to " + o.out) << "\n";
  }
  return 0;
}

}  // namespace

Runner register_srdf(CLI::App& app) {
  auto o = std::make_shared<SrdfOptions>();
  CLI::App* cmd = app.add_subcommand(
      "srdf", "generate disabled collision pairs for a robot without an SRDF (prints SRDF XML)");
  add_common(*cmd, *o);
  cmd->add_option("--samples", o->samples, "random configurations within the limits")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  cmd->add_option("--rng-seed", o->seed, "sampling seed")->capture_default_str();
  cmd->add_option("--out,-o", o->out, "write the SRDF here instead of stdout");
  return [o] { return run_srdf(*o); };
}

}  // namespace trajcal::cli
