add_executable(trajcal
  main.cpp
  cli_common.cpp
  cmd_info.cpp
  cmd_fk.cpp
  cmd_ik.cpp
  cmd_traj.cpp
  cmd_mbm.cpp
  cmd_srdf.cpp
  cmd_plan.cpp
  cmd_batch.cpp
  cmd_pcr.cpp
  cmd_observe.cpp
  cmd_calibrate.cpp
  cmd_calibrate_arm.cpp
  cmd_calibrate_tendons.cpp
  cmd_learn_fk.cpp
  cmd_execute.cpp
)
target_link_libraries(trajcal PRIVATE trajcal_batch trajcal::hardware trajcal_kdl_baseline trajcal_moveit_baseline nlohmann_json::nlohmann_json CLI11::CLI11 yaml-cpp)
set_target_properties(trajcal PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

# Batch-job runner (batch_runner.hpp): thread pool, atomic per-job results, resume, progress,
# MPI / SLURM-array scale-out. MPI is only initialised when the process runs under mpirun/srun.
find_package(Threads REQUIRED)
find_package(MPI REQUIRED COMPONENTS CXX)
add_library(trajcal_batch STATIC batch_runner.cpp)
target_link_libraries(trajcal_batch
  PUBLIC trajcal::problems nlohmann_json::nlohmann_json
  PRIVATE yaml-cpp Threads::Threads MPI::MPI_CXX)
