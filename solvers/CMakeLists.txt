find_package(Ceres REQUIRED)
pkg_check_modules(IPOPT REQUIRED IMPORTED_TARGET ipopt)

file(GLOB TRAJCAL_SOLVER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(trajcal_solvers ${TRAJCAL_SOLVER_SOURCES})
target_link_libraries(trajcal_solvers
  PUBLIC trajcal::problems
  PRIVATE Ceres::ceres PkgConfig::IPOPT)
add_library(trajcal::solvers ALIAS trajcal_solvers)
