# GoogleTest suite, one executable per source file, mirroring the source layout
# (tests/problems/test_chain.cpp tests problems/chain.cpp, ...). KDL, through our own URDF
# conversion in tests/support, is the oracle for the kinematics.
find_package(GTest REQUIRED)
include(GoogleTest)

if(NOT TARGET trajcal_test_support)
  add_subdirectory(support)
endif()

# trajcal_add_test(<target> <source> [LIBS ...])
function(trajcal_add_test name source)
  cmake_parse_arguments(ARG "" "" "LIBS" ${ARGN})
  add_executable(${name} ${source})
  target_link_libraries(${name} PRIVATE trajcal_test_support trajcal::problems GTest::gtest_main
                        ${ARG_LIBS})
  gtest_discover_tests(${name}
    WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR}
    DISCOVERY_TIMEOUT 60
    PROPERTIES TIMEOUT 120)
endfunction()

set(TRAJCAL_PROBLEM_TESTS
  test_kinematics     # whole-tree FK and frame Jacobians vs KDL and finite differences
  test_chain          # Chain tip pose / frames / Jacobian vs KDL and finite differences
  test_dh             # standard DH == modified DH == generated URDF == KDL DH chains
  test_seed_arm       # seed-arm and medarm wrist centres == DESIGN.md Eq. 5
  test_dual_arm       # medarm DualArm
  test_urdf_loader    # URDF contents and error messages
  test_robot          # robot lookup, robot YAML, loader error messages
  test_configuration  # parse_vector / check_configuration
  test_pcr_params     # PCR presets and validation
  test_pcr_model      # CC kinematics of the parallel continuum robot
  test_pcr_motor      # motor + gearbox + tendon transmission model of the PCR
  test_pcr_logs       # PCR motor / tracker log files
  test_text_files     # CSV cells, atomic writes
  test_dynamics       # RNEA / CRBA / Coriolis / gravity vs KDL, properties, energy
  test_no_alloc       # counting operator new/delete + malloc: hot loops allocate nothing
)
foreach(test IN LISTS TRAJCAL_PROBLEM_TESTS)
  trajcal_add_test(problems_${test} problems/${test}.cpp)
endforeach()

# End-to-end tests of the command-line program (tests/apps/test_cli*.cpp run the built
# `trajcal` binary), when it is part of the build.
if(TARGET trajcal)
  file(GLOB TRAJCAL_CLI_TESTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/apps/test_cli*.cpp)
  foreach(source IN LISTS TRAJCAL_CLI_TESTS)
    get_filename_component(stem ${source} NAME_WE)
    trajcal_add_test(apps_${stem} ${source} LIBS nlohmann_json::nlohmann_json)
    target_compile_definitions(apps_${stem} PRIVATE TRAJCAL_BINARY="$<TARGET_FILE:trajcal>")
    add_dependencies(apps_${stem} trajcal)
  endforeach()
endif()

trajcal_add_test(problems_test_fast_math problems/test_fast_math.cpp)
trajcal_add_test(problems_test_ik_problem problems/test_ik_problem.cpp)
trajcal_add_test(problems_test_waypoints_csv problems/test_waypoints_csv.cpp)
trajcal_add_test(problems_test_scene problems/test_scene.cpp)

# Solver backends (tests/solvers/test_*.cpp mirrors solvers/*.cpp).
file(GLOB TRAJCAL_SOLVER_TESTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/solvers/test_*.cpp)
foreach(source IN LISTS TRAJCAL_SOLVER_TESTS)
  get_filename_component(stem ${source} NAME_WE)
  trajcal_add_test(solvers_${stem} ${source} LIBS trajcal::solvers)
endforeach()

# Calibration (tests/calibration/test_*.cpp mirrors calibration/*.cpp); the tendon tests
# generate their logs with the PCR simulator of planners/.
file(GLOB TRAJCAL_CALIBRATION_TESTS CONFIGURE_DEPENDS
     ${CMAKE_CURRENT_SOURCE_DIR}/calibration/test_*.cpp)
foreach(source IN LISTS TRAJCAL_CALIBRATION_TESTS)
  get_filename_component(stem ${source} NAME_WE)
  trajcal_add_test(calibration_${stem} ${source} LIBS trajcal::calibration trajcal::planners)
endforeach()

# Hardware (tests/hardware/test_*.cpp mirrors hardware/*.cpp): CAN transports, protocols,
# simulated drives, the executor; nothing needs real CAN hardware.
file(GLOB TRAJCAL_HARDWARE_TESTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/hardware/test_*.cpp)
foreach(source IN LISTS TRAJCAL_HARDWARE_TESTS)
  get_filename_component(stem ${source} NAME_WE)
  trajcal_add_test(hardware_${stem} ${source} LIBS trajcal::hardware)
endforeach()

# Planners (tests/planners/test_*.cpp mirrors planners/*.cpp).
file(GLOB TRAJCAL_PLANNER_TESTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/planners/test_*.cpp)
foreach(source IN LISTS TRAJCAL_PLANNER_TESTS)
  get_filename_component(stem ${source} NAME_WE)
  trajcal_add_test(planners_${stem} ${source} LIBS trajcal::planners)
endforeach()

# Collision tests compare with the MoveIt-style baseline checker too.
if(TARGET planners_test_collision)
  target_link_libraries(planners_test_collision PRIVATE trajcal_moveit_baseline)
endif()

# Binaries that count allocations get the counting operator new / malloc replacements.
foreach(test problems_test_no_alloc planners_test_nurbs_no_alloc planners_test_feedrate
             problems_test_pcr_model problems_test_pcr_motor planners_test_pcr_control
             solvers_test_pcr_rod planners_test_pcr_sim
             problems_test_dynamics solvers_test_momentum_observer
             hardware_test_simulated_drives hardware_test_executor hardware_test_pcr_executor
             calibration_test_learned_fk)
  if(TARGET ${test})
    target_sources(${test} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/support/allocation_counter.cpp)
  endif()
endforeach()

# --- Batch runner (apps/batch_runner.*) ----------------------------------------------------
# Unit tests of the runner, plus a small probe program that test_batch_runner starts under
# `mpirun --oversubscribe --allow-run-as-root -np 2` (skipped when mpirun is not on PATH).
# MPI and Threads are found again here: imported targets found in apps/ are not visible here.
if(TARGET trajcal_batch AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/apps/test_batch_runner.cpp)
  find_package(Threads REQUIRED)
  if(NOT TARGET MPI::MPI_CXX)
    find_package(MPI REQUIRED COMPONENTS CXX)
  endif()
  add_executable(apps_mpi_batch_probe apps/mpi_batch_probe.cpp)
  target_link_libraries(apps_mpi_batch_probe PRIVATE trajcal_batch)
  trajcal_add_test(apps_test_batch_runner apps/test_batch_runner.cpp
                   LIBS trajcal_batch nlohmann_json::nlohmann_json)
  target_compile_definitions(apps_test_batch_runner PRIVATE
    TRAJCAL_MPI_PROBE="$<TARGET_FILE:apps_mpi_batch_probe>")
  add_dependencies(apps_test_batch_runner apps_mpi_batch_probe)
endif()

# The dynamics tests integrate free motion with CVODE (energy conservation).
if(TARGET problems_test_dynamics)
  find_package(SUNDIALS REQUIRED)
  target_link_libraries(problems_test_dynamics PRIVATE SUNDIALS::cvode SUNDIALS::nvecserial
                        SUNDIALS::sunmatrixdense SUNDIALS::sunlinsoldense)
endif()
