#pragma once
// Joint-vector parsing and checks at the CLI/file boundary.
#include <Eigen/Core>
#include <string>
#include <vector>

namespace trajcal {

// "q1 q2 ..." (spaces and/or commas). Throws trajcal::Error naming the bad token.
Eigen::VectorXd parse_vector(const std::string& text, const std::string& what);

struct LimitViolation {
  int index;
  std::string joint;
  double value, lower, upper;
};

// Throws when the count differs from names.size() or any value is NaN/inf (naming the joint);
// returns the joints outside [lower, upper].
std::vector<LimitViolation> check_configuration(const Eigen::VectorXd& q,
                                                const std::vector<std::string>& names,
                                                const Eigen::VectorXd& lower,
                                                const Eigen::VectorXd& upper,
                                                const std::string& what);

}  // namespace trajcal
