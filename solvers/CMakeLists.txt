find_package(Ceres REQUIRED)
pkg_check_modules(IPOPT REQUIRED IMPORTED_TARGET ipopt)
# SUNDIALS 6.4 (Debian 12): CVODE integrates the PCR rod (pcr_rod.cpp), KINSOL solves its
# shooting system. The SUNDIALS:: targets are interface aliases of the *_shared libraries.
find_package(SUNDIALS REQUIRED)

file(GLOB TRAJCAL_SOLVER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(trajcal_solvers ${TRAJCAL_SOLVER_SOURCES})
target_link_libraries(trajcal_solvers
  PUBLIC trajcal::problems
  PRIVATE Ceres::ceres PkgConfig::IPOPT
          SUNDIALS::cvode SUNDIALS::kinsol SUNDIALS::nvecserial SUNDIALS::sunmatrixdense
          SUNDIALS::sunlinsoldense SUNDIALS::sunnonlinsolfixedpoint)
add_library(trajcal::solvers ALIAS trajcal_solvers)
