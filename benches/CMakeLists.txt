# Google Benchmark binaries; KDL (through tests/support) is the side-by-side baseline.
find_package(benchmark REQUIRED)

if(NOT TARGET trajcal_test_support)
  add_subdirectory(${PROJECT_SOURCE_DIR}/tests/support ${CMAKE_BINARY_DIR}/tests/support)
endif()

add_executable(bench_kinematics bench_kinematics.cpp)
target_link_libraries(bench_kinematics PRIVATE trajcal::problems trajcal_test_support
                      benchmark::benchmark)


add_executable(bench_trajectory bench_trajectory.cpp)
target_link_libraries(bench_trajectory PRIVATE trajcal::planners benchmark::benchmark)

add_executable(bench_collision bench_collision.cpp)
target_link_libraries(bench_collision PRIVATE trajcal_moveit_baseline trajcal_test_support
                      benchmark::benchmark)

add_executable(bench_pcr bench_pcr.cpp)
target_link_libraries(bench_pcr PRIVATE trajcal::planners benchmark::benchmark)

add_executable(bench_learned_fk bench_learned_fk.cpp)
target_link_libraries(bench_learned_fk PRIVATE trajcal::calibration benchmark::benchmark)

add_executable(bench_observer bench_observer.cpp)
target_link_libraries(bench_observer PRIVATE trajcal::planners trajcal_test_support
                      benchmark::benchmark)

add_executable(bench_executor bench_executor.cpp)
target_link_libraries(bench_executor PRIVATE trajcal::hardware)

add_executable(bench_pcr_executor bench_pcr_executor.cpp)
target_link_libraries(bench_pcr_executor PRIVATE trajcal::hardware)
