find_package(GTest REQUIRED)
include(GoogleTest)

# C++ unit and behaviour tests, against the public headers only (as a user of the installed package
# sees the library): what a test needs from inside a layer is a documented public API of that layer.
add_executable(crmap_tests
  cpp/test_backends.cpp
  cpp/test_checksum.cpp
  cpp/test_concurrency.cpp
  cpp/test_eigen.cpp
  cpp/test_eval.cpp
  cpp/test_exchange.cpp
  cpp/test_exchange_policy.cpp
  cpp/test_hostile_inputs.cpp
  cpp/test_integration.cpp
  cpp/test_map.cpp
  cpp/test_pose_uncertainty.cpp
  cpp/test_math.cpp
  cpp/test_parse.cpp
  cpp/test_sensors.cpp
  cpp/test_soak.cpp
  cpp/test_storage.cpp
  cpp/test_tier.cpp
  cpp/test_frame_evidence.cpp
  cpp/test_frames.cpp
  cpp/test_traversal.cpp)
find_package(nlohmann_json CONFIG REQUIRED)
target_link_libraries(crmap_tests PRIVATE crmap crmap_eval crmap_exchange PkgConfig::SODIUM crmap_flags nlohmann_json::nlohmann_json GTest::gtest_main OpenVDB::openvdb TBB::tbb ZLIB::ZLIB zstd::libzstd_shared)
target_compile_definitions(crmap_tests PRIVATE CRMAP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
# The relay tests run `crmap exchange-relay` as a separate process when the tool is built.
if(TARGET crmap_cli)
  target_compile_definitions(crmap_tests PRIVATE CRMAP_CLI_PATH="$<TARGET_FILE:crmap_cli>")
  add_dependencies(crmap_tests crmap_cli)
endif()
# The PCL adapters and exports (tests/cpp/test_pcl.cpp), with PCL's headers and its two libraries by
# file (as libcrmap links them), compiled for the vector baseline PCL was built for (sensors/CMakeLists.txt).
if(CRMAP_HAVE_PCL)
  target_sources(crmap_tests PRIVATE cpp/test_pcl.cpp)
  target_include_directories(crmap_tests SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
  target_link_libraries(crmap_tests PRIVATE $<TARGET_FILE:pcl_io> $<TARGET_FILE:pcl_common>)
  if(CRMAP_NATIVE_ARCH AND CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64)$")  # AVX is x86's
    set_source_files_properties(cpp/test_pcl.cpp PROPERTIES COMPILE_OPTIONS "-mno-avx")
  endif()
endif()
gtest_discover_tests(crmap_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)

# Python tests, against the module in build/python and Debian's interpreter.
if(CRMAP_HAVE_PYTHON AND TARGET crmap_cli)
  add_test(NAME python COMMAND ${CRMAP_PYTHON_EXECUTABLE} -m pytest -q -p no:cacheprovider ${CMAKE_CURRENT_SOURCE_DIR}/python)
  set_tests_properties(python PROPERTIES TIMEOUT 900
    ENVIRONMENT "PYTHONPATH=${PROJECT_BINARY_DIR}/python;CRMAP_TOOL=$<TARGET_FILE:crmap_cli>")
endif()

# A project outside the tree builds and runs against the installed package (CMake and pkg-config).
add_test(NAME install_consumer COMMAND ${PROJECT_SOURCE_DIR}/scripts/test-install ${PROJECT_BINARY_DIR})
set_tests_properties(install_consumer PROPERTIES TIMEOUT 600)

# Benchmarks are not tests: a smoke run only checks that every micro-benchmark runs.
if(TARGET crmap_micro)
  add_test(NAME micro_benchmarks_smoke COMMAND crmap_micro --benchmark_min_time=0.001)
  set_tests_properties(micro_benchmarks_smoke PROPERTIES TIMEOUT 300)
endif()

# The README's C++ and Python examples, extracted from README.md, built against this tree and run.
add_test(NAME readme_examples COMMAND ${PROJECT_SOURCE_DIR}/tests/readme/run_examples.sh ${PROJECT_BINARY_DIR})
set_tests_properties(readme_examples PROPERTIES TIMEOUT 300)
