# trajcal_solvers: see README.md. No sources yet; the target exists so later modules and the
# CLI link against the final dependency order (problems <- solvers <- planners/calibration <- hardware).
add_library(trajcal_solvers INTERFACE)
target_link_libraries(trajcal_solvers INTERFACE trajcal::problems)
add_library(trajcal::solvers ALIAS trajcal_solvers)
