add_executable(trajcal
  main.cpp
  cli_common.cpp
  cmd_info.cpp
  cmd_fk.cpp
  cmd_ik.cpp
  cmd_traj.cpp
)
target_link_libraries(trajcal PRIVATE trajcal::hardware trajcal_kdl_baseline nlohmann_json::nlohmann_json CLI11::CLI11 yaml-cpp)
set_target_properties(trajcal PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
