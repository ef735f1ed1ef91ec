# Map storage, integration, map I/O. Links down to the kernels only.
add_library(crmap_engine OBJECT
  src/checksum.cpp
  src/geometry.cpp
  src/integrator.cpp
  src/map.cpp
  src/map_io.cpp
  src/prior.cpp)
target_include_directories(crmap_engine
  PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(crmap_engine PUBLIC crmap_kernels PRIVATE crmap_flags OpenVDB::openvdb TBB::tbb)
