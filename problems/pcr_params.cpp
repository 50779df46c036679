#include "problems/pcr_params.hpp"

#include <cmath>

#include "problems/error.hpp"

namespace trajcal {

double PcrParameters::exclusion_radius() const {
  const double half = 0.5 * arm_length * max_curvature;
  return 2.0 * std::sin(half) / max_curvature;
}

void PcrParameters::validate(const std::string& source) const {
  auto positive = [&](double v, const char* field) {
    if (!(std::isfinite(v) && v > 0.0))
      throw Error(source + ": pcr." + field + " must be a positive number (got " +
                  std::to_string(v) + ")");
  };
  positive(arm_length, "arm_length");
  positive(tendon_offset, "tendon_offset");
  positive(gear_ratio, "gear_ratio");
  positive(spindle_radius, "spindle_radius");
  positive(max_curvature, "max_curvature");
  positive(beam.thickness, "beam.thickness");
  positive(beam.width, "beam.width");
  positive(beam.youngs_modulus, "beam.youngs_modulus");
  if (bases.size() < 2) throw Error(source + ": pcr.bases needs at least two arms");
  for (size_t i = 0; i < bases.size(); ++i)
    if (!bases[i].allFinite())
      throw Error(source + ": pcr.bases[" + std::to_string(i) + "] is not finite");
  // Tendon calibration: empty, or one value per arm meeting `ok` (described by `rule`).
  auto per_arm = [&](const std::vector<double>& v, const char* field, bool (*ok)(double),
                     const char* rule) {
    if (v.empty()) return;
    if (v.size() != bases.size())
      throw Error(source + ": pcr.tendon_calibration." + field + " has " +
                  std::to_string(v.size()) + " values for " + std::to_string(bases.size()) +
                  " arms");
    for (size_t i = 0; i < v.size(); ++i)
      if (!std::isfinite(v[i]) || !ok(v[i]))
        throw Error(source + ": pcr.tendon_calibration." + field + "[" + std::to_string(i) +
                    "] must be " + rule + " (got " + std::to_string(v[i]) + ")");
  };
  per_arm(
      tendon_calibration.ratio, "ratio", [](double v) { return v > 0.0; }, "> 0");
  per_arm(
      tendon_calibration.zero_offset, "zero_offset", [](double) { return true; }, "finite");
  per_arm(
      tendon_calibration.deadband, "deadband", [](double v) { return v >= 0.0; }, ">= 0");
  if (max_curvature * arm_length >= 2.0 * M_PI)
    throw Error(source + ": pcr.max_curvature * arm_length must stay below 2 pi (a full circle)");
}

}  // namespace trajcal
