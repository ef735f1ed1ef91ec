# The crmap command-line tool: consumes the library, parses the command line, prints.
find_package(CLI11 CONFIG REQUIRED)
find_package(nlohmann_json CONFIG REQUIRED)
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
  crmap/relay_cmd.cpp)
# Installed, the tool finds crmap's libraries beside it (<prefix>/bin/../lib) without LD_LIBRARY_PATH.
file(RELATIVE_PATH CRMAP_BIN_TO_LIBDIR "${CMAKE_INSTALL_FULL_BINDIR}" "${CMAKE_INSTALL_FULL_LIBDIR}")
set_target_properties(crmap_cli PROPERTIES OUTPUT_NAME crmap INSTALL_RPATH "$ORIGIN/${CRMAP_BIN_TO_LIBDIR}")
target_link_libraries(crmap_cli PRIVATE crmap crmap_eval crmap_exchange crmap_bench crmap_flags CLI11::CLI11 nlohmann_json::nlohmann_json TBB::tbb)
install(TARGETS crmap_cli RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
