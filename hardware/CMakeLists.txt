# trajcal_hardware: running plans on robots (see README.md): CAN frames and transports, drive
# protocols, simulated drives, the executor. Sits on top of planners and calibration.
file(GLOB TRAJCAL_HARDWARE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
find_package(Threads REQUIRED)
if(TRAJCAL_HARDWARE_SOURCES)
  add_library(trajcal_hardware ${TRAJCAL_HARDWARE_SOURCES})
  target_link_libraries(trajcal_hardware PUBLIC trajcal::planners trajcal::calibration
                        PRIVATE Threads::Threads)
else()
  add_library(trajcal_hardware INTERFACE)
  target_link_libraries(trajcal_hardware INTERFACE trajcal::planners trajcal::calibration)
endif()
add_library(trajcal::hardware ALIAS trajcal_hardware)
