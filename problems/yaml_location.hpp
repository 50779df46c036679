#pragma once
// "FILE:LINE" of a YAML node for error messages (yaml-cpp marks are 0-based), or FILE alone when
// the node is undefined or carries no mark. Shared by every loader of YAML input.
#include <yaml-cpp/yaml.h>

#include <string>

namespace trajcal {

inline std::string yaml_location(const std::string& path, const YAML::Node& node) {
  if (!node.IsDefined()) return path;
  const YAML::Mark mark = node.Mark();
  return mark.line < 0 ? path : path + ":" + std::to_string(mark.line + 1);
}

}  // namespace trajcal
