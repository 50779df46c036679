cmake_minimum_required(VERSION 3.22)
project(trajcal VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

option(TRAJCAL_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(TRAJCAL_BUILD_TESTS "Build the GoogleTest suite" ON)
option(TRAJCAL_BUILD_BENCHES "Build the Google Benchmark binaries" ON)
set(TRAJCAL_SHARED_DIR "${CMAKE_SOURCE_DIR}/../shared" CACHE PATH
    "Folder with external robots and benchmarks (tests skip when absent)")

add_compile_options(-Wall -Wextra)
if(TRAJCAL_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
  # Under __SANITIZE_ADDRESS__ Eigen switches to its own aligned allocator, while the Debian
  # libraries built without ASan (OMPL, KDL) use malloc: template instances shared between them
  # then free with the wrong allocator (a heap-buffer-overflow report inside OMPL's projection
  # setup). glibc's malloc is 16-byte aligned on x86-64, which is all Eigen asks for here.
  add_compile_definitions(EIGEN_MALLOC_ALREADY_ALIGNED=1)
endif()

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(yaml-cpp REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
find_package(CLI11 REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(URDFDOM REQUIRED IMPORTED_TARGET urdfdom)
pkg_check_modules(TINYXML REQUIRED IMPORTED_TARGET tinyxml)
pkg_check_modules(CONSOLE_BRIDGE REQUIRED IMPORTED_TARGET console_bridge)
# KDL: a test oracle and a benchmark baseline only (benches/baselines, tests/support).
pkg_check_modules(OROCOS_KDL REQUIRED IMPORTED_TARGET orocos-kdl)

# Bundled robots, scenes and jobs: the embedded defaults every command falls back to.
set(TRAJCAL_EXAMPLES_DIR "${CMAKE_SOURCE_DIR}/examples")

add_subdirectory(problems)
add_subdirectory(solvers)
add_subdirectory(planners)
add_subdirectory(calibration)
add_subdirectory(hardware)
add_subdirectory(benches/baselines)
add_subdirectory(apps)

if(TRAJCAL_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(TRAJCAL_BUILD_BENCHES)
  add_subdirectory(benches)
endif()
