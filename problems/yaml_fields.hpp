#pragma once
// Typed, checked access to the fields of a YAML input file: every failure is one trajcal::Error
// "FILE:LINE: what ..." (yaml_location). Shared by the plan-job and observer-scenario loaders.
#include <yaml-cpp/yaml.h>

#include <string>
#include <vector>

namespace trajcal {

class YamlInput {
 public:
  explicit YamlInput(std::string path) : path_(std::move(path)) {}
  const std::string& path() const { return path_; }
  std::string at(const YAML::Node& node) const;  // "FILE:LINE" (or FILE)
  [[noreturn]] void fail(const YAML::Node& node, const std::string& what) const;

 private:
  std::string path_;
};

// `map` must be a mapping whose keys are all in `allowed` (the message lists them).
void check_keys(const YamlInput& f, const YAML::Node& map, const std::string& what,
                const std::vector<std::string>& allowed);
// A required child; fails at the parent (the mapping that lacks it) when absent or null.
YAML::Node require(const YamlInput& f, const YAML::Node& map, const char* key,
                   const std::string& what);
double number(const YamlInput& f, const YAML::Node& node, const std::string& what);  // finite
long long integer(const YamlInput& f, const YAML::Node& node, const std::string& what);
bool boolean(const YamlInput& f, const YAML::Node& node, const std::string& what);
std::string text(const YamlInput& f, const YAML::Node& node, const std::string& what);

}  // namespace trajcal
