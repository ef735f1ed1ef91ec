# libFuzzer targets for every parser (clang only; scripts/fuzz builds and runs them). Each feeds its
# input to one reader and accepts only crmap's own errors: any other exception, crash, leak or
# undefined behaviour is a finding.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "CRMAP_BUILD_FUZZERS needs clang (CXX=clang++)")
endif()
set(CRMAP_FUZZ_TARGETS pcd png pfm xyz graph carmen calib poses tum map_file map_file_parsed bt)
foreach(t ${CRMAP_FUZZ_TARGETS})
  add_executable(fuzz_${t} fuzz_${t}.cpp)
  target_link_libraries(fuzz_${t} PRIVATE crmap crmap_flags)
  target_include_directories(fuzz_${t} PRIVATE ${PROJECT_SOURCE_DIR}/sensors/src ${PROJECT_SOURCE_DIR}/engine/src)
  target_link_options(fuzz_${t} PRIVATE -fsanitize=fuzzer,address,undefined)
  target_compile_options(fuzz_${t} PRIVATE -fsanitize=fuzzer)
endforeach()
target_link_libraries(fuzz_map_file_parsed PRIVATE OpenVDB::openvdb)
add_executable(fuzz_seed_map seed_map.cpp)
target_link_libraries(fuzz_seed_map PRIVATE crmap crmap_flags)
target_link_options(fuzz_seed_map PRIVATE -fsanitize=address,undefined)
