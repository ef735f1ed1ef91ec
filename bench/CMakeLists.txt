# Google Benchmark micro-benchmarks of the pieces of the integration pipeline.
find_package(benchmark CONFIG REQUIRED)
add_executable(crmap_micro micro.cpp)
target_link_libraries(crmap_micro PRIVATE crmap crmap_flags benchmark::benchmark OpenVDB::openvdb TBB::tbb)
target_include_directories(crmap_micro PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
