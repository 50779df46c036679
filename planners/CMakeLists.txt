# trajcal_planners: NURBS curves and fitting, feed-rate planning and interpolation (issue #4);
# OMPL + FCL planning and batch jobs come with issue #5.
file(GLOB TRAJCAL_PLANNER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
if(TRAJCAL_PLANNER_SOURCES)
  add_library(trajcal_planners ${TRAJCAL_PLANNER_SOURCES})
  target_link_libraries(trajcal_planners PUBLIC trajcal::solvers)
else()
  add_library(trajcal_planners INTERFACE)
  target_link_libraries(trajcal_planners INTERFACE trajcal::solvers)
endif()
add_library(trajcal::planners ALIAS trajcal_planners)
