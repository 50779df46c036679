// trajcal info / trajcal robots
#include <cstdio>
#include <iostream>

#include "apps/cli_common.hpp"
#include "apps/commands.hpp"

namespace trajcal::cli {
namespace {

nlohmann::json pcr_json(const PcrParameters& p) {
  nlohmann::json bases = nlohmann::json::array();
  for (const auto& b : p.bases) bases.push_back({b.x(), b.y()});
  nlohmann::json calibration = nullptr;
  if (!p.tendon_calibration.empty())
    calibration = {{"ratio", p.tendon_calibration.ratio},
                   {"zero_offset_rad", p.tendon_calibration.zero_offset},
                   {"deadband_m", p.tendon_calibration.deadband}};
  return {{"arm_length_m", p.arm_length},
          {"tendon_calibration", calibration},
          {"bases_m", bases},
          {"tendon_offset_m", p.tendon_offset},
          {"gear_ratio", p.gear_ratio},
          {"spindle_radius_m", p.spindle_radius},
          {"max_curvature_per_m", p.max_curvature},
          {"exclusion_radius_m", p.exclusion_radius()},
          {"motor_angle_per_curvature_rad_m", p.motor_angle_per_curvature()},
          {"beam",
           {{"material", p.beam.material},
            {"thickness_m", p.beam.thickness},
            {"width_m", p.beam.width},
            {"youngs_modulus_pa", p.beam.youngs_modulus}}}};
}

void print_pcr(const RobotDescription& d) {
  const PcrParameters& p = *d.pcr;
  std::printf("robot: %s (planar parallel continuum robot, %d arms)\nsource: %s\n", p.name.c_str(),
              p.num_arms(), d.source.c_str());
  std::printf("  arm length l            %s m\n", format_number(p.arm_length, 4).c_str());
  for (int i = 0; i < p.num_arms(); ++i)
    std::printf("  base O%d                 (%s, %s) m\n", i + 1,
                format_number(p.bases[i].x(), 4).c_str(), format_number(p.bases[i].y(), 4).c_str());
  std::printf("  tendon offset l_t       %s m\n", format_number(p.tendon_offset, 4).c_str());
  std::printf("  gear ratio G            %s\n", format_number(p.gear_ratio, 1).c_str());
  std::printf("  spindle radius r_m      %s m\n", format_number(p.spindle_radius, 5).c_str());
  std::printf("  max curvature           %s 1/m (exclusion radius %s m)\n",
              format_number(p.max_curvature, 3).c_str(),
              format_number(p.exclusion_radius(), 4).c_str());
  std::printf("  motor angle / curvature %s rad m\n",
              format_number(p.motor_angle_per_curvature(), 4).c_str());
  std::printf("  beam                    %s, %s x %s m, E = %s GPa\n", p.beam.material.c_str(),
              format_number(p.beam.thickness, 6).c_str(), format_number(p.beam.width, 5).c_str(),
              format_number(p.beam.youngs_modulus / 1e9, 1).c_str());
  const PcrTendonCalibration& c = p.tendon_calibration;
  for (int i = 0; i < p.num_arms() && !c.empty(); ++i)
    std::printf("  tendon calibration %d    ratio %s, zero offset %s rad, dead-band %s mm\n", i,
                format_number(c.ratio.empty() ? 1.0 : c.ratio[i], 6).c_str(),
                format_number(c.zero_offset.empty() ? 0.0 : c.zero_offset[i], 5).c_str(),
                format_number(c.deadband.empty() ? 0.0 : c.deadband[i] * 1e3, 4).c_str());
}

nlohmann::json robot_json(const Robot& robot) {
  const Model& m = *robot.model;
  nlohmann::json joints = nlohmann::json::array();
  for (int i = 0; i < m.nq(); ++i) {
    const Joint& j = m.joints()[m.q_joints()[i]];
    joints.push_back({{"index", i},
                      {"name", j.name},
                      {"type", to_string(j.type)},
                      {"lower", number_or_null(j.limits.lower)},
                      {"upper", number_or_null(j.limits.upper)},
                      {"velocity", number_or_null(j.limits.velocity)},
                      {"effort", number_or_null(j.limits.effort)},
                      {"parent_link", m.links()[j.parent_link].name},
                      {"child_link", m.links()[j.child_link].name}});
  }
  nlohmann::json chains = nlohmann::json::array();
  for (const NamedChain& c : robot.chains)
    chains.push_back({{"name", c.name},
                      {"base", c.chain.base_frame()},
                      {"tip", c.chain.tip_frame()},
                      {"joints", c.chain.joint_names()},
                      {"q_indices", c.chain.q_indices()}});
  nlohmann::json frames = nlohmann::json::array();
  for (const Frame& f : m.frames())
    frames.push_back({{"name", f.name}, {"link", m.links()[f.link].name}, {"is_link", f.is_link}});
  nlohmann::json out = {{"robot", robot.name},
                        {"kind", robot.dual_arm ? "dual_arm" : "serial"},
                        {"source", robot.source},
                        {"nq", m.nq()},
                        {"units", {{"revolute", "rad, rad/s, Nm"}, {"prismatic", "m, m/s, N"}}},
                        {"joints", joints},
                        {"chains", chains},
                        {"frames", frames}};
  if (robot.dual_arm) {
    nlohmann::json shared = nlohmann::json::array();
    for (int i : robot.dual_arm->shared_q()) shared.push_back(m.q_names()[i]);
    out["dual_arm"] = {{"left", robot.dual_arm->left_name()},
                       {"right", robot.dual_arm->right_name()},
                       {"shared_joints", shared}};
  }
  if (robot.srdf) {
    out["srdf"] = {{"groups", nlohmann::json::array()},
                   {"group_states", nlohmann::json::array()},
                   {"disabled_collision_pairs", robot.srdf->disabled_collisions.size()}};
    for (const SrdfGroup& g : robot.srdf->groups) out["srdf"]["groups"].push_back(g.name);
    for (const SrdfGroupState& s : robot.srdf->group_states)
      out["srdf"]["group_states"].push_back(s.name);
  }
  return out;
}

void print_robot(const Robot& robot) {
  const Model& m = *robot.model;
  std::printf("robot: %s (%s, %d joints, %zu links)\nsource: %s\n\n", robot.name.c_str(),
              robot.dual_arm ? "dual-arm" : "serial", m.nq(), m.links().size(),
              robot.source.c_str());
  std::printf("joints (configuration order; revolute in rad, prismatic in m):\n");
  std::printf("  %3s  %-22s %-10s %10s %10s %12s %10s\n", "#", "name", "type", "lower", "upper",
              "vel [/s]", "effort");
  for (int i = 0; i < m.nq(); ++i) {
    const Joint& j = m.joints()[m.q_joints()[i]];
    std::printf("  %3d  %-22s %-10s %10s %10s %12s %10s\n", i, j.name.c_str(), to_string(j.type),
                format_number(j.limits.lower, 4).c_str(), format_number(j.limits.upper, 4).c_str(),
                format_number(j.limits.velocity, 4).c_str(),
                format_number(j.limits.effort, 1).c_str());
  }
  std::printf("\nchains:\n");
  for (const NamedChain& c : robot.chains) {
    std::printf("  %-16s %s -> %s (%d joints:", c.name.c_str(), c.chain.base_frame().c_str(),
                c.chain.tip_frame().c_str(), c.chain.dof());
    for (const std::string& n : c.chain.joint_names()) std::printf(" %s", n.c_str());
    std::printf(")\n");
  }
  if (robot.dual_arm) {
    std::printf("\ndual arm: left = %s, right = %s, shared joints:",
                robot.dual_arm->left_name().c_str(), robot.dual_arm->right_name().c_str());
    if (robot.dual_arm->shared_q().empty()) std::printf(" none");
    for (int i : robot.dual_arm->shared_q()) std::printf(" %s", m.q_names()[i].c_str());
    std::printf("\n");
  }
  if (robot.srdf) {
    std::printf("\nsrdf: %zu groups, %zu group states (", robot.srdf->groups.size(),
                robot.srdf->group_states.size());
    for (size_t i = 0; i < robot.srdf->group_states.size(); ++i)
      std::printf("%s%s", i ? ", " : "", robot.srdf->group_states[i].name.c_str());
    std::printf("), %zu disabled collision pairs\n", robot.srdf->disabled_collisions.size());
  }
  std::printf("\nframes (%zu):", m.frames().size());
  for (size_t i = 0; i < m.frames().size(); ++i)
    std::printf("%s%s", i % 6 == 0 ? "\n  " : "  ", m.frames()[i].name.c_str());
  std::printf("\n");
}

}  // namespace

Runner register_info(CLI::App& app) {
  auto options = std::make_shared<CommonOptions>();
  CLI::App* cmd =
      app.add_subcommand("info", "joints (name, type, limits), chains and frames of a robot");
  add_common(*cmd, *options);
  return [options] {
    const RobotDescription d = load_robot_description(options->robot);
    if (d.kind == RobotKind::Pcr) {
      if (options->json) {
        std::cout << nlohmann::json{{"robot", d.pcr->name},
                                    {"kind", "pcr"},
                                    {"source", d.source},
                                    {"pcr", pcr_json(*d.pcr)}}
                         .dump(2)
                  << "\n";
      } else {
        print_pcr(d);
      }
      return 0;
    }
    if (options->json)
      std::cout << robot_json(*d.robot).dump(2) << "\n";
    else
      print_robot(*d.robot);
    return 0;
  };
}

Runner register_robots(CLI::App& app) {
  auto json = std::make_shared<bool>(false);
  CLI::App* cmd = app.add_subcommand("robots", "list the bundled robots");
  cmd->add_flag("--json", *json, "print exactly one JSON object on stdout");
  return [json] {
    const auto names = bundled_robot_names();
    if (*json) {
      std::cout << nlohmann::json{{"robot_dir", bundled_robot_dir()}, {"robots", names}}.dump(2)
                << "\n";
    } else {
      std::printf("bundled robots (%s):\n", bundled_robot_dir().c_str());
      for (const auto& n : names) std::printf("  %s\n", n.c_str());
    }
    return 0;
  };
}

}  // namespace trajcal::cli
