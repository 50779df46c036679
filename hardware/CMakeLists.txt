# trajcal_hardware: see README.md. No sources yet; the target exists so later modules and the
# CLI link against the final dependency order (problems <- solvers <- planners/calibration <- hardware).
add_library(trajcal_hardware INTERFACE)
target_link_libraries(trajcal_hardware INTERFACE trajcal::planners trajcal::calibration)
add_library(trajcal::hardware ALIAS trajcal_hardware)
