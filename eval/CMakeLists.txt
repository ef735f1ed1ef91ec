# Measures of a map (crm.md §6), the log-odds baselines, the evaluation scenarios and the sensor
# experiments: consumes the public API only. Typed results, with their JSON and markdown beside them.
add_library(crmap_eval SHARED src/metrics.cpp src/logodds.cpp src/real_data.cpp src/scenario.cpp src/scenario_format.cpp
            src/experiment_stereo.cpp src/experiment_fusion.cpp src/experiment_real.cpp src/experiment_pose.cpp)
add_library(crmap::eval ALIAS crmap_eval)
target_include_directories(crmap_eval PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
                                             $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
find_package(nlohmann_json CONFIG REQUIRED)
# The public headers declare the JSON formatters (nlohmann/json_fwd.hpp), so nlohmann_json is part of
# the interface, built and installed (crmapConfig.cmake finds it for an installed consumer).
target_link_libraries(crmap_eval PUBLIC crmap nlohmann_json::nlohmann_json PRIVATE crmap_flags)
if(CRMAP_HAVE_OCTOMAP)
  target_include_directories(crmap_eval SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS})
  target_link_libraries(crmap_eval PRIVATE ${OCTOMAP_LIBRARIES})
  target_compile_definitions(crmap_eval PRIVATE CRMAP_HAVE_OCTOMAP=1)
else()
  target_compile_definitions(crmap_eval PRIVATE CRMAP_HAVE_OCTOMAP=0)
endif()
set_target_properties(crmap_eval PROPERTIES VERSION ${PROJECT_VERSION} SOVERSION ${PROJECT_VERSION_MAJOR}.${PROJECT_VERSION_MINOR})
