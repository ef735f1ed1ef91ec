# The crmap command-line tool: consumes the library, parses the command line, prints.
find_package(CLI11 CONFIG REQUIRED)
find_package(nlohmann_json CONFIG REQUIRED)
find_package(ZLIB REQUIRED)
add_executable(crmap_cli
  crmap/main.cpp
  crmap/bench.cpp
  crmap/common.cpp
  crmap/demo.cpp
  crmap/eval_cmd.cpp
  crmap/exchange_cmd.cpp
  crmap/experiments.cpp
  crmap/export.cpp
  crmap/map_cmd.cpp
  crmap/png.cpp
  crmap/relay_cmd.cpp
  crmap/slice.cpp)
set_target_properties(crmap_cli PROPERTIES OUTPUT_NAME crmap)
target_link_libraries(crmap_cli PRIVATE crmap crmap_eval crmap_exchange crmap_flags CLI11::CLI11 nlohmann_json::nlohmann_json ZLIB::ZLIB TBB::tbb)
# OctoMap is the peer `crmap bench` measures against; without it the bench says so and skips it.
if(CRMAP_HAVE_OCTOMAP)
  target_include_directories(crmap_cli SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS})
  target_link_libraries(crmap_cli PRIVATE ${OCTOMAP_LIBRARIES})
  target_compile_definitions(crmap_cli PRIVATE CRMAP_HAVE_OCTOMAP=1)
else()
  target_compile_definitions(crmap_cli PRIVATE CRMAP_HAVE_OCTOMAP=0)
endif()
# OpenCV's imgproc draws the demo's slice figure (axes, text, colour bars, sensor path); without it
# the demo writes the plain two-panel picture and says so.
if(CRMAP_HAVE_OPENCV)
  target_include_directories(crmap_cli SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
  target_link_libraries(crmap_cli PRIVATE ${OpenCV_LIBS})
  target_compile_definitions(crmap_cli PRIVATE CRMAP_HAVE_OPENCV=1)
else()
  target_compile_definitions(crmap_cli PRIVATE CRMAP_HAVE_OPENCV=0)
endif()
install(TARGETS crmap_cli RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
