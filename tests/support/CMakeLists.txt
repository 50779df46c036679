# Test and benchmark support: our own urdfdom -> KDL conversion, the KDL DH oracle, random
# configurations and finite differences. KDL is only an oracle and a baseline here.
find_package(PkgConfig REQUIRED)
if(NOT TARGET PkgConfig::OROCOS_KDL)
  pkg_check_modules(OROCOS_KDL REQUIRED IMPORTED_TARGET orocos-kdl)
endif()
if(NOT TARGET PkgConfig::URDFDOM)
  pkg_check_modules(URDFDOM REQUIRED IMPORTED_TARGET urdfdom)
endif()

get_filename_component(TRAJCAL_SHARED_DIR_ABS "${TRAJCAL_SHARED_DIR}" ABSOLUTE
                       BASE_DIR "${PROJECT_SOURCE_DIR}")
get_filename_component(TRAJCAL_EXAMPLES_DIR_ABS "${TRAJCAL_EXAMPLES_DIR}" ABSOLUTE
                       BASE_DIR "${PROJECT_SOURCE_DIR}")

add_library(trajcal_test_support STATIC
  kdl_from_urdf.cpp
  test_support.cpp
)
target_include_directories(trajcal_test_support PUBLIC ${PROJECT_SOURCE_DIR})
target_compile_definitions(trajcal_test_support PUBLIC
  TRAJCAL_SHARED_DIR="${TRAJCAL_SHARED_DIR_ABS}"
  TRAJCAL_EXAMPLES_DIR="${TRAJCAL_EXAMPLES_DIR_ABS}")
target_link_libraries(trajcal_test_support
  PUBLIC trajcal::problems Eigen3::Eigen PkgConfig::OROCOS_KDL PkgConfig::URDFDOM)
