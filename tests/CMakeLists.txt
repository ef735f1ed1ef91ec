find_package(GTest REQUIRED)
include(GoogleTest)

# C++ unit and behaviour tests. They may include engine internals (engine/src) to test them directly.
add_executable(crmap_tests
  cpp/test_integration.cpp
  cpp/test_map.cpp
  cpp/test_math.cpp
  cpp/test_traversal.cpp)
target_link_libraries(crmap_tests PRIVATE crmap crmap_flags GTest::gtest_main OpenVDB::openvdb TBB::tbb)
target_include_directories(crmap_tests PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
target_compile_definitions(crmap_tests PRIVATE CRMAP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
gtest_discover_tests(crmap_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)
