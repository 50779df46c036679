# trajcal_calibration: see README.md. No sources yet; the target exists so later modules and the
# CLI link against the final dependency order (problems <- solvers <- planners/calibration <- hardware).
add_library(trajcal_calibration INTERFACE)
target_link_libraries(trajcal_calibration INTERFACE trajcal::solvers)
add_library(trajcal::calibration ALIAS trajcal_calibration)
