#pragma once
// The parts of MoveIt's SRDF that trajcal uses: planning groups (chains, joints, links,
// subgroups), group states, and disabled collision pairs.
#include <map>
#include <string>
#include <utility>
#include <vector>

namespace trajcal {

struct SrdfGroup {
  std::string name;
  std::vector<std::pair<std::string, std::string>> chains;  // (base_link, tip_link)
  std::vector<std::string> joints, links, subgroups;
};

struct SrdfGroupState {
  std::string name, group;
  std::map<std::string, double> joint_values;  // rad / m
};

struct SrdfDisabledPair {
  std::string link1, link2, reason;
};

struct Srdf {
  std::string robot_name;
  std::vector<SrdfGroup> groups;
  std::vector<SrdfGroupState> group_states;
  std::vector<SrdfDisabledPair> disabled_collisions;

  const SrdfGroup* find_group(const std::string& name) const;
};

Srdf load_srdf_file(const std::string& path);
Srdf load_srdf_string(const std::string& xml, const std::string& source = "<string>");

}  // namespace trajcal
