# KDL baselines run side by side with our solvers by `trajcal ik-bench` and the benches.
add_library(trajcal_kdl_baseline STATIC kdl_ik.cpp)
target_include_directories(trajcal_kdl_baseline PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(trajcal_kdl_baseline PUBLIC trajcal::problems PkgConfig::OROCOS_KDL)

# MoveIt-style OMPL + FCL planning baseline for `trajcal mbm` and the planning bench.
add_library(trajcal_moveit_baseline STATIC moveit_fcl_baseline.cpp)
target_include_directories(trajcal_moveit_baseline PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(trajcal_moveit_baseline PUBLIC trajcal::planners)
