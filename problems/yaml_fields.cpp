#include "problems/yaml_fields.hpp"

#include <algorithm>
#include <cmath>

#include "problems/error.hpp"
#include "problems/yaml_location.hpp"

namespace trajcal {

std::string YamlInput::at(const YAML::Node& node) const {
  return yaml_location(path_, node);
}

void YamlInput::fail(const YAML::Node& node, const std::string& what) const {
  throw Error(at(node) + ": " + what);
}

void check_keys(const YamlInput& f, const YAML::Node& map, const std::string& what,
                const std::vector<std::string>& allowed) {
  if (!map.IsMap()) f.fail(map, what + " must be a mapping");
  for (const auto& kv : map) {
    const std::string key = kv.first.as<std::string>();
    if (std::find(allowed.begin(), allowed.end(), key) != allowed.end()) continue;
    std::string expected;
    for (const std::string& s : allowed) expected += (expected.empty() ? "" : ", ") + s;
    f.fail(kv.first, "unknown key '" + key + "' in " + what + " (expected " + expected + ")");
  }
}

YAML::Node require(const YamlInput& f, const YAML::Node& map, const char* key,
                   const std::string& what) {
  const YAML::Node node = map[key];
  if (!node || node.IsNull()) f.fail(map, what + " is missing");
  return node;
}

double number(const YamlInput& f, const YAML::Node& node, const std::string& what) {
  if (!node.IsScalar()) f.fail(node, what + " must be a number");
  double v = 0.0;
  try {
    v = node.as<double>();
  } catch (const YAML::Exception&) {
    f.fail(node, what + " must be a number (got '" + node.as<std::string>() + "')");
  }
  if (!std::isfinite(v))
    f.fail(node, what + " is not finite (got '" + node.as<std::string>() + "')");
  return v;
}

long long integer(const YamlInput& f, const YAML::Node& node, const std::string& what) {
  const double v = number(f, node, what);
  if (v != std::floor(v) || std::abs(v) > 9e15) f.fail(node, what + " must be an integer");
  return static_cast<long long>(v);
}

bool boolean(const YamlInput& f, const YAML::Node& node, const std::string& what) {
  if (!node.IsScalar()) f.fail(node, what + " must be true or false");
  try {
    return node.as<bool>();
  } catch (const YAML::Exception&) {
    f.fail(node, what + " must be true or false (got '" + node.as<std::string>() + "')");
  }
}

std::string text(const YamlInput& f, const YAML::Node& node, const std::string& what) {
  if (!node.IsScalar()) f.fail(node, what + " must be a string");
  return node.as<std::string>();
}

}  // namespace trajcal
