#pragma once
// Shared plumbing of the trajcal commands: robot loading, number formatting, JSON helpers and
// the one-line error/warning convention ("trajcal: error: ..." on stderr, exit 2).
#include <CLI/CLI.hpp>
#include <Eigen/Geometry>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "problems/robot.hpp"

namespace trajcal::cli {

constexpr int kExitBadInput = 2;

struct CommonOptions {
  std::string robot = "medarm";
  bool json = false;
};

void add_common(CLI::App& cmd, CommonOptions& options);

void warn(const std::string& message);

// JSON numbers cannot be infinite: unbounded limits become null.
nlohmann::json number_or_null(double v);
nlohmann::json to_json(const Eigen::VectorXd& v);
nlohmann::json pose_to_json(const Eigen::Isometry3d& T);

std::string format_number(double v, int precision = 6);

}  // namespace trajcal::cli
