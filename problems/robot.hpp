#pragma once
// A robot as the CLI and the solvers see it: the kinematic Model, named chains, an optional
// dual-arm pairing and SRDF, or (for continuum robots) a PCR parameter set.
//
// Robots are addressed by name (a bundled robot in examples/robots, or any directory on
// TRAJCAL_ROBOT_PATH) or by path: a robot YAML (.yaml/.yml) or a URDF (.urdf/.xml). A bare
// URDF gets one chain per leaf link (root -> leaf); any chain can also be named BASE:TIP.
//
// Robot YAML (all paths relative to the YAML file):
//   name: medarm
//   urdf: medarm.urdf            # or  dh: {convention: standard|modified, angle_unit: deg|rad,
//   srdf: medarm.srdf            #          base_link: base, joints: [{name, link, theta, d, a,
//   tool_frames:                 #          alpha, type, lower, upper, velocity, effort}, ...]}
//     left_tool: {parent: left_link7, xyz: [0, 0, 0.1], rpy: [0, 0, 0]}
//   chains:
//     left_arm: torso -> left_tool
//   dual_arm: {left: left_arm, right: right_arm}
//   pcr: {...}                   # a continuum robot instead (see pcr_params.hpp)
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "problems/chain.hpp"
#include "problems/model.hpp"
#include "problems/pcr_params.hpp"
#include "problems/srdf.hpp"

namespace trajcal {

struct NamedChain {
  std::string name;
  Chain chain;
};

// Two chains from a common base over one configuration vector (Model::q_names order). Joints
// on both chains (a torso) are shared.
class DualArm {
 public:
  DualArm() = default;
  DualArm(const Model& model, std::string left_name, Chain left, std::string right_name,
          Chain right);

  const Chain& left() const { return left_; }
  const Chain& right() const { return right_; }
  const std::string& left_name() const { return left_name_; }
  const std::string& right_name() const { return right_name_; }
  // Configuration indices used by both chains.
  const std::vector<int>& shared_q() const { return shared_q_; }
  int nq() const { return nq_; }

  // Per-arm tip poses in the common base frame from the whole-robot configuration.
  // Allocation-free.
  Eigen::Isometry3d left_pose(const Eigen::Ref<const Eigen::VectorXd>& q) const;
  Eigen::Isometry3d right_pose(const Eigen::Ref<const Eigen::VectorXd>& q) const;
  void poses(const Eigen::Ref<const Eigen::VectorXd>& q, Eigen::Isometry3d& left,
             Eigen::Isometry3d& right) const;

 private:
  Chain left_, right_;
  std::string left_name_, right_name_;
  std::vector<int> shared_q_;
  int nq_ = 0;
};

class Robot {
 public:
  std::string name;
  std::string source;  // file the robot was loaded from
  std::shared_ptr<const Model> model;
  std::vector<NamedChain> chains;
  std::optional<DualArm> dual_arm;
  std::optional<Srdf> srdf;

  // NAME (a named chain) or BASE:TIP (any two frames). Throws trajcal::Error.
  Chain resolve_chain(const std::string& spec) const;
  const NamedChain* find_chain(const std::string& name) const;
};

enum class RobotKind { Kinematic, Pcr };

struct RobotDescription {
  RobotKind kind = RobotKind::Kinematic;
  std::string source;
  std::optional<Robot> robot;        // kind == Kinematic
  std::optional<PcrParameters> pcr;  // kind == Pcr
};

// Name or path -> file path. Throws trajcal::Error listing the bundled robots when unknown.
std::string resolve_robot_path(const std::string& name_or_path);
std::vector<std::string> bundled_robot_names();
std::string bundled_robot_dir();

RobotDescription load_robot_description(const std::string& name_or_path);
// Kinematic robots only; a PCR description throws.
Robot load_robot(const std::string& name_or_path);
PcrParameters load_pcr(const std::string& name_or_path);

}  // namespace trajcal
