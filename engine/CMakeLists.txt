# Map storage, integration (sequential, cpu, opencl), map I/O. Links down to the kernels only.
set(CRMAP_KERNEL_DIR ${PROJECT_SOURCE_DIR}/kernels)
set(CRMAP_KERNEL_SOURCE_CPP ${CMAKE_CURRENT_BINARY_DIR}/kernel_source.cpp)
add_custom_command(
  OUTPUT ${CRMAP_KERNEL_SOURCE_CPP}
  COMMAND ${CMAKE_COMMAND} -DTYPES=${CRMAP_KERNEL_DIR}/include/crmap/kernels/crm_types.h
          -DLANES=${CRMAP_KERNEL_DIR}/include/crmap/kernels/crm_lanes.h
          -DMATH=${CRMAP_KERNEL_DIR}/include/crmap/kernels/crm_math.h -DCL=${CRMAP_KERNEL_DIR}/cl/crm_kernels.cl
          -DPIPELINE=${CRMAP_KERNEL_DIR}/cl/crm_pipeline.cl
          -DOUT=${CRMAP_KERNEL_SOURCE_CPP} -P ${PROJECT_SOURCE_DIR}/cmake/embed_kernels.cmake
  DEPENDS ${CRMAP_KERNEL_DIR}/include/crmap/kernels/crm_types.h ${CRMAP_KERNEL_DIR}/include/crmap/kernels/crm_lanes.h
          ${CRMAP_KERNEL_DIR}/include/crmap/kernels/crm_math.h
          ${CRMAP_KERNEL_DIR}/cl/crm_kernels.cl ${CRMAP_KERNEL_DIR}/cl/crm_pipeline.cl
          ${PROJECT_SOURCE_DIR}/cmake/embed_kernels.cmake
  COMMENT "Embedding the OpenCL kernel sources")

add_library(crmap_engine OBJECT
  src/checksum.cpp
  src/files.cpp
  src/geometry.cpp
  src/integrator.cpp
  src/flat_array.cpp
  src/map.cpp
  src/map_io.cpp
  src/pipeline.cpp
  src/prior.cpp
  src/vdb_check.cpp)
target_include_directories(crmap_engine
  PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
# Eigen is public: crmap/eigen.h adapts Eigen's poses and point matrices to the API's types.
target_link_libraries(crmap_engine PUBLIC crmap_kernels Eigen3::Eigen PRIVATE crmap_flags OpenVDB::openvdb TBB::tbb zstd::libzstd_shared ZLIB::ZLIB)
# The map-file check (src/vdb_check.cpp) reads OpenVDB's compressed chunks as OpenVDB does: zlib, and
# blosc where this OpenVDB was built with it (Debian's is).
if(OpenVDB_USES_BLOSC)
  target_link_libraries(crmap_engine PRIVATE Blosc::blosc)
endif()

if(CRMAP_HAVE_OPENCL)
  target_sources(crmap_engine PRIVATE src/opencl_backend.cpp ${CRMAP_KERNEL_SOURCE_CPP})
  # The kernels are one string literal, longer than the 65,536 characters -Wpedantic (Clang's) holds
  # every compiler to.
  set_source_files_properties(${CRMAP_KERNEL_SOURCE_CPP} PROPERTIES COMPILE_OPTIONS -Wno-overlength-strings)
  target_link_libraries(crmap_engine PRIVATE OpenCL::OpenCL)
else()
  target_sources(crmap_engine PRIVATE src/opencl_unavailable.cpp)
endif()
