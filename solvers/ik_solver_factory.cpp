#include "problems/error.hpp"
#include "solvers/ik_solver.hpp"

namespace trajcal {

std::unique_ptr<IkSolver> make_ik_solver(const std::string& backend, const IkProblem& problem) {
  if (backend == "ceres") return make_ceres_ik(problem);
  if (backend == "ipopt") return make_ipopt_ik(problem);
  throw Error("unknown IK solver '" + backend + "' (expected ceres or ipopt)");
}

}  // namespace trajcal
