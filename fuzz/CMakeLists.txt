# libFuzzer targets for every parser (clang only; scripts/fuzz builds and runs them). Each feeds its
# input to one reader and accepts only crmap's own errors: any other exception, crash, leak or
# undefined behaviour is a finding.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "CRMAP_BUILD_FUZZERS needs clang (CXX=clang++)")
endif()
set(CRMAP_FUZZ_TARGETS pcd png pfm xyz inflate graph carmen calib poses tum map_file map_file_parsed map_section bt)
if(CRMAP_HAVE_PCL)
  list(APPEND CRMAP_FUZZ_TARGETS ply)  # read_ply: crmap's header check, then PCL's PLY reader
endif()
foreach(t ${CRMAP_FUZZ_TARGETS})
  add_executable(fuzz_${t} fuzz_${t}.cpp)
  target_link_libraries(fuzz_${t} PRIVATE crmap crmap_flags)
  target_link_options(fuzz_${t} PRIVATE -fsanitize=fuzzer,address,undefined)
  target_compile_options(fuzz_${t} PRIVATE -fsanitize=fuzzer)
endforeach()
target_link_libraries(fuzz_map_file_parsed PRIVATE OpenVDB::openvdb)
target_link_libraries(fuzz_map_section PRIVATE zstd::libzstd_shared)
# Map deltas: the decoders and a receiver, behind a valid team tag.
add_executable(fuzz_delta fuzz_delta.cpp)
target_link_libraries(fuzz_delta PRIVATE crmap crmap_exchange PkgConfig::SODIUM crmap_flags)
target_link_options(fuzz_delta PRIVATE -fsanitize=fuzzer,address,undefined)
target_compile_options(fuzz_delta PRIVATE -fsanitize=fuzzer)
add_executable(fuzz_seed_delta seed_delta.cpp)
target_link_libraries(fuzz_seed_delta PRIVATE crmap_exchange crmap_flags)
target_link_options(fuzz_seed_delta PRIVATE -fsanitize=address,undefined)
add_executable(fuzz_seed_map seed_map.cpp)
target_link_libraries(fuzz_seed_map PRIVATE crmap crmap_flags zstd::libzstd_shared)
target_link_options(fuzz_seed_map PRIVATE -fsanitize=address,undefined)
# The crafted hostile cases of tests/cpp/test_hostile_inputs.cpp, as seeds.
add_executable(fuzz_seed_hostile seed_hostile.cpp)
target_link_libraries(fuzz_seed_hostile PRIVATE ZLIB::ZLIB crmap_flags)
target_link_options(fuzz_seed_hostile PRIVATE -fsanitize=address,undefined)
# PLY seeds: a map exported by the library and clouds written by hand (PCL builds only).
if(CRMAP_HAVE_PCL)
  add_executable(fuzz_seed_ply seed_ply.cpp)
  target_link_libraries(fuzz_seed_ply PRIVATE crmap crmap_flags)
  target_link_options(fuzz_seed_ply PRIVATE -fsanitize=address,undefined)
endif()
