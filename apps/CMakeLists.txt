# The crmap command-line tool: consumes the library, parses the command line, prints.
find_package(CLI11 CONFIG REQUIRED)
find_package(nlohmann_json CONFIG REQUIRED)
find_package(ZLIB REQUIRED)
add_executable(crmap_cli
  crmap/main.cpp
  crmap/demo.cpp
  crmap/png.cpp
  crmap/slice.cpp)
set_target_properties(crmap_cli PROPERTIES OUTPUT_NAME crmap)
target_link_libraries(crmap_cli PRIVATE crmap crmap_flags CLI11::CLI11 nlohmann_json::nlohmann_json ZLIB::ZLIB)
install(TARGETS crmap_cli RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
