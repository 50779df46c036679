# trajcal_calibration: offline identification (see README.md): link calibration and
# identifiability, PCR tendon calibration, learned forward kinematics.
find_package(Ceres REQUIRED)
file(GLOB TRAJCAL_CALIBRATION_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(trajcal_calibration ${TRAJCAL_CALIBRATION_SOURCES})
target_link_libraries(trajcal_calibration
  PUBLIC trajcal::solvers nlohmann_json::nlohmann_json
  PRIVATE Ceres::ceres yaml-cpp)
add_library(trajcal::calibration ALIAS trajcal_calibration)
