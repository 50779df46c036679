#include "apps/cli_common.hpp"

#include <cmath>
#include <cstdio>
#include <iostream>

namespace trajcal::cli {

void add_common(CLI::App& cmd, CommonOptions& options) {
  cmd.add_option("--robot,-r", options.robot,
                 "robot name (bundled: see 'trajcal robots') or a robot .yaml / .urdf file")
      ->capture_default_str();
  cmd.add_flag("--json", options.json, "print exactly one JSON object on stdout");
}

void warn(const std::string& message) {
  std::cerr << "trajcal: warning: " << message << "\n";
}

nlohmann::json number_or_null(double v) {
  return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr);
}

nlohmann::json to_json(const Eigen::VectorXd& v) {
  nlohmann::json out = nlohmann::json::array();
  for (Eigen::Index i = 0; i < v.size(); ++i) out.push_back(number_or_null(v[i]));
  return out;
}

nlohmann::json pose_to_json(const Eigen::Isometry3d& T) {
  const Eigen::Quaterniond q(T.linear());
  nlohmann::json matrix = nlohmann::json::array();
  for (int r = 0; r < 4; ++r) {
    nlohmann::json row = nlohmann::json::array();
    for (int c = 0; c < 4; ++c) row.push_back(T.matrix()(r, c));
    matrix.push_back(row);
  }
  const Eigen::Vector3d p = T.translation();
  return {{"position", {p.x(), p.y(), p.z()}},
          {"quaternion_wxyz", {q.w(), q.x(), q.y(), q.z()}},
          {"matrix", matrix}};
}

std::string format_number(double v, int precision) {
  if (std::isinf(v)) return v > 0 ? "inf" : "-inf";
  if (std::fabs(v) < 0.5 * std::pow(10.0, -precision)) v = 0.0;  // no "-0.000000"
  char buffer[64];
  std::snprintf(buffer, sizeof buffer, "%.*f", precision, v);
  return buffer;
}

}  // namespace trajcal::cli
