# The shared math header (C++ and OpenCL C from one text).
add_library(crmap_kernels INTERFACE)
target_include_directories(crmap_kernels INTERFACE
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
