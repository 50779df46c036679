# trajcal_planners: NURBS curves and fitting, feed-rate planning and interpolation; collision
# checking (FCL), OMPL planning, plan jobs.
find_package(fcl REQUIRED)
find_package(ompl REQUIRED)
find_package(Boost REQUIRED COMPONENTS serialization filesystem system)
file(GLOB TRAJCAL_PLANNER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(trajcal_planners ${TRAJCAL_PLANNER_SOURCES})
target_include_directories(trajcal_planners SYSTEM PUBLIC ${OMPL_INCLUDE_DIRS})
target_link_libraries(trajcal_planners
  PUBLIC trajcal::solvers fcl ${OMPL_LIBRARIES} Boost::serialization Boost::filesystem
         Boost::system nlohmann_json::nlohmann_json
  PRIVATE yaml-cpp)
add_library(trajcal::planners ALIAS trajcal_planners)
