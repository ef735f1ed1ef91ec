# The research harness as a library: throughput against the peers (`crmap bench`), batched against
# sequential CRM (`crmap divergence`), the lean tier's factor census (`crmap census`) and the multi-robot
# exchange simulation (`crmap exchange-sim`).
# Typed options in, typed results out; the tool and the bindings write them as JSON or tables.
find_package(nlohmann_json CONFIG REQUIRED)
add_library(crmap_bench SHARED src/hku_frames.cpp src/throughput.cpp src/throughput_runs.cpp src/throughput_format.cpp
                        src/census.cpp src/demo.cpp src/divergence.cpp src/machine.cpp src/settings.cpp src/stats.cpp src/text.cpp
                        src/exchange_sim.cpp src/exchange_sim_data.cpp src/exchange_sim_team.cpp)
add_library(crmap::bench ALIAS crmap_bench)
target_include_directories(crmap_bench PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
                                              $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(crmap_bench PUBLIC crmap crmap_eval crmap_exchange PRIVATE crmap_flags nlohmann_json::nlohmann_json TBB::tbb)
# OctoMap is the peer the throughput benchmark measures against; without it the benchmark says so.
if(CRMAP_HAVE_OCTOMAP)
  target_include_directories(crmap_bench SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS})
  target_link_libraries(crmap_bench PRIVATE ${OCTOMAP_LIBRARIES})
  target_compile_definitions(crmap_bench PRIVATE CRMAP_HAVE_OCTOMAP=1)
else()
  target_compile_definitions(crmap_bench PRIVATE CRMAP_HAVE_OCTOMAP=0)
endif()
set_target_properties(crmap_bench PROPERTIES VERSION ${PROJECT_VERSION} SOVERSION ${PROJECT_VERSION_MAJOR}.${PROJECT_VERSION_MINOR})

# Google Benchmark micro-benchmarks of the pieces of the integration pipeline.
if(CRMAP_BUILD_BENCH)
  find_package(benchmark CONFIG REQUIRED)
  add_executable(crmap_micro micro.cpp)
  target_link_libraries(crmap_micro PRIVATE crmap crmap_flags benchmark::benchmark)
endif()
