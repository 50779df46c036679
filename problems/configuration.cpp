#include "problems/configuration.hpp"

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <sstream>

#include "problems/error.hpp"

namespace trajcal {

Eigen::VectorXd parse_vector(const std::string& text, const std::string& what) {
  std::vector<double> values;
  std::string token;
  std::string cleaned = text;
  for (char& c : cleaned)
    if (c == ',' || c == '\t' || c == '\n') c = ' ';
  std::istringstream in(cleaned);
  while (in >> token) {
    errno = 0;
    char* end = nullptr;
    const double v = std::strtod(token.c_str(), &end);
    if (end == token.c_str() || *end != '\0' || errno == ERANGE)
      throw Error(what + ": value " + std::to_string(values.size() + 1) + " '" + token +
                  "' is not a number");
    values.push_back(v);
  }
  return Eigen::Map<Eigen::VectorXd>(values.data(), static_cast<Eigen::Index>(values.size()));
}

std::vector<LimitViolation> check_configuration(const Eigen::VectorXd& q,
                                                const std::vector<std::string>& names,
                                                const Eigen::VectorXd& lower,
                                                const Eigen::VectorXd& upper,
                                                const std::string& what) {
  if (q.size() != static_cast<Eigen::Index>(names.size())) {
    std::ostringstream msg;
    msg << what << ": expected " << names.size() << " joint values (";
    for (size_t i = 0; i < names.size(); ++i) msg << (i ? " " : "") << names[i];
    msg << "), got " << q.size();
    throw Error(msg.str());
  }
  std::vector<LimitViolation> violations;
  for (Eigen::Index i = 0; i < q.size(); ++i) {
    if (!std::isfinite(q[i]))
      throw Error(what + ": value " + std::to_string(i + 1) + " for joint '" + names[i] +
                  "' is not finite");
    if (q[i] < lower[i] || q[i] > upper[i])
      violations.push_back({static_cast<int>(i), names[i], q[i], lower[i], upper[i]});
  }
  return violations;
}

}  // namespace trajcal
