#include "solvers/ik_solver.hpp"

namespace trajcal {

const char* to_string(IkStatus status) {
  switch (status) {
    case IkStatus::Success: return "success";
    case IkStatus::NotConverged: return "not_converged";
    case IkStatus::InvalidInput: return "invalid_input";
  }
  return "unknown";
}

}  // namespace trajcal
