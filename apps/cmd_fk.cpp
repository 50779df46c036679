// trajcal fk: poses of chain tips and named frames at one configuration.
#include <cstdio>
#include <iostream>

#include "apps/cli_common.hpp"
#include "apps/commands.hpp"
#include "problems/configuration.hpp"
#include "problems/error.hpp"
#include "problems/kinematics.hpp"

namespace trajcal::cli {
namespace {

struct FkOptions : CommonOptions {
  std::string q;
  std::vector<std::string> chains;
  std::vector<std::string> frames;
  bool strict = false;
};

// Joint values, or the name of an SRDF group state (joints it does not name stay at the
// middle of their limits).
Eigen::VectorXd configuration_from(const Robot& robot, const std::string& text) {
  const Model& m = *robot.model;
  if (robot.srdf && text.find_first_of("0123456789") == std::string::npos) {
    for (const SrdfGroupState& state : robot.srdf->group_states) {
      if (state.name != text) continue;
      Eigen::VectorXd q = m.neutral_configuration();
      for (const auto& [joint, value] : state.joint_values) {
        const int j = m.find_joint(joint);
        if (j >= 0 && m.joints()[j].q_index >= 0 && m.joints()[j].is_independent())
          q[m.joints()[j].q_index] = value;
      }
      return q;
    }
  }
  return parse_vector(text, "--q");
}

struct Row {
  std::string name, reference, chain;
  Eigen::Isometry3d pose;
};

}  // namespace

Runner register_fk(CLI::App& app) {
  auto o = std::make_shared<FkOptions>();
  CLI::App* cmd = app.add_subcommand(
      "fk", "forward kinematics: position [m], quaternion (w x y z) and 4x4 matrix of frames");
  add_common(*cmd, *o);
  cmd->add_option("--q", o->q,
                  "joint values in rad (m for prismatic), in the order 'trajcal info' lists, or "
                  "an SRDF group state name (e.g. home)")
      ->required();
  cmd->add_option("--chain,-c", o->chains,
                  "chain NAME or BASE:TIP (repeatable; default: every chain)");
  cmd->add_option("--frame,-f", o->frames, "named frame, in the root frame (repeatable)");
  cmd->add_flag("--strict", o->strict,
                "joint values outside the limits are an error, not a warning");
  return [o] {
    const Robot robot = load_robot(o->robot);
    const Model& m = *robot.model;
    const Eigen::VectorXd q = configuration_from(robot, o->q);
    const auto violations =
        check_configuration(q, m.q_names(), m.lower_limits(), m.upper_limits(), "--q");
    std::vector<std::string> warnings;
    for (const LimitViolation& v : violations) {
      const std::string msg = "joint '" + v.joint + "' value " + format_number(v.value, 6) +
                              " is outside its limits [" + format_number(v.lower, 6) + ", " +
                              format_number(v.upper, 6) + "]";
      if (o->strict) throw Error("--q: " + msg + " (--strict)");
      warnings.push_back(msg);
      warn(msg);
    }

    std::vector<Row> rows;
    std::vector<std::pair<std::string, Chain>> chains;
    if (o->chains.empty() && o->frames.empty())
      for (const NamedChain& c : robot.chains) chains.emplace_back(c.name, c.chain);
    for (const std::string& spec : o->chains) chains.emplace_back(spec, robot.resolve_chain(spec));
    Eigen::VectorXd qc;
    for (const auto& [name, chain] : chains) {
      qc.resize(chain.dof());
      chain.extract(q, qc);
      rows.push_back({chain.tip_frame(), chain.base_frame(), name, chain.tip_pose(qc)});
    }
    if (!o->frames.empty()) {
      KinematicsData data(m);
      forward_kinematics(m, data, q);
      for (const std::string& f : o->frames)
        rows.push_back({f, m.links()[0].name, "", frame_pose(m, data, m.frame(f))});
    }

    if (o->json) {
      nlohmann::json frames = nlohmann::json::array();
      for (const Row& r : rows) {
        nlohmann::json j = pose_to_json(r.pose);
        j["frame"] = r.name;
        j["reference"] = r.reference;
        if (!r.chain.empty()) j["chain"] = r.chain;
        frames.push_back(j);
      }
      std::cout << nlohmann::json{{"robot", robot.name},
                                  {"joint_names", m.q_names()},
                                  {"q", to_json(q)},
                                  {"frames", frames},
                                  {"warnings", warnings}}
                       .dump(2)
                << "\n";
      return 0;
    }
    std::printf("robot: %s, q [rad]:", robot.name.c_str());
    for (Eigen::Index i = 0; i < q.size(); ++i) std::printf(" %s", format_number(q[i], 4).c_str());
    std::printf("\n");
    for (const Row& r : rows) {
      const Eigen::Vector3d p = r.pose.translation();
      const Eigen::Quaterniond quat(r.pose.linear());
      std::printf("\n%s in %s%s\n", r.name.c_str(), r.reference.c_str(),
                  r.chain.empty() ? "" : (" (chain " + r.chain + ")").c_str());
      std::printf("  position [m]          %12s %12s %12s\n", format_number(p.x(), 9).c_str(),
                  format_number(p.y(), 9).c_str(), format_number(p.z(), 9).c_str());
      std::printf("  quaternion (w x y z)  %12s %12s %12s %12s\n",
                  format_number(quat.w(), 9).c_str(), format_number(quat.x(), 9).c_str(),
                  format_number(quat.y(), 9).c_str(), format_number(quat.z(), 9).c_str());
      std::printf("  matrix\n");
      for (int i = 0; i < 4; ++i)
        std::printf("    %12s %12s %12s %12s\n", format_number(r.pose.matrix()(i, 0), 9).c_str(),
                    format_number(r.pose.matrix()(i, 1), 9).c_str(),
                    format_number(r.pose.matrix()(i, 2), 9).c_str(),
                    format_number(r.pose.matrix()(i, 3), 9).c_str());
    }
    return 0;
  };
}

}  // namespace trajcal::cli
