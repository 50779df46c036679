# trajcal_planners: see README.md. No sources yet; the target exists so later modules and the
# CLI link against the final dependency order (problems <- solvers <- planners/calibration <- hardware).
add_library(trajcal_planners INTERFACE)
target_link_libraries(trajcal_planners INTERFACE trajcal::solvers)
add_library(trajcal::planners ALIAS trajcal_planners)
