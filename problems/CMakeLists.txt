add_library(trajcal_problems
  model.cpp
  kinematics.cpp
  chain.cpp
  urdf_loader.cpp
  dh.cpp
  srdf.cpp
  pcr_params.cpp
  pcr_model.cpp
  pcr_motor.cpp
  dynamics.cpp
  pcr_logs.cpp
  text_files.cpp
  yaml_fields.cpp
  robot.cpp
  configuration.cpp
  ik_problem.cpp
  pose_text.cpp
  waypoints_csv.cpp
  scene.cpp
)
target_include_directories(trajcal_problems PUBLIC ${PROJECT_SOURCE_DIR})
target_compile_definitions(trajcal_problems PRIVATE
  TRAJCAL_EXAMPLES_DIR="${TRAJCAL_EXAMPLES_DIR}")
target_link_libraries(trajcal_problems
  PUBLIC Eigen3::Eigen
  PRIVATE yaml-cpp PkgConfig::URDFDOM PkgConfig::TINYXML PkgConfig::CONSOLE_BRIDGE)
add_library(trajcal::problems ALIAS trajcal_problems)
