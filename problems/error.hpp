#pragma once
// One exception type for every bad-input path. The message names what is wrong and where
// (file:line, joint name, frame name) so the CLI can print it as a single line.
#include <stdexcept>
#include <string>

namespace trajcal {

class Error : public std::runtime_error {
 public:
  explicit Error(const std::string& message) : std::runtime_error(message) {}
};

}  // namespace trajcal
