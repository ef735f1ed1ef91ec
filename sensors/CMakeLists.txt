# Forward models, frontends, readers and simulated sensors. Links down to the engine.
add_library(crmap_sensors OBJECT
  src/camera.cpp
  src/datasets.cpp
  src/frame.cpp
  src/hku.cpp
  src/image.cpp
  src/lidar.cpp
  src/pcd.cpp
  src/pose_uncertainty.cpp
  src/png_write.cpp
  src/scene.cpp
  src/slice_image.cpp)
target_include_directories(crmap_sensors
  PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(crmap_sensors PUBLIC crmap_engine PRIVATE crmap_flags ZLIB::ZLIB BZip2::BZip2)

# PNG decoding through libpng (Debian libpng-dev); the shared library crmap links it (top-level CMakeLists).
target_link_libraries(crmap_sensors PRIVATE PNG::PNG)
target_sources(crmap_sensors PRIVATE src/octomap_io.cpp src/filters.cpp src/stereo_match.cpp)

# Optional peers: OctoMap for .bt import/export, OpenCV (calib3d) for the SGBM stereo matcher.
if(CRMAP_HAVE_OCTOMAP)
  target_include_directories(crmap_sensors SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS})
  target_compile_definitions(crmap_sensors PRIVATE CRMAP_HAVE_OCTOMAP=1)
else()
  target_compile_definitions(crmap_sensors PRIVATE CRMAP_HAVE_OCTOMAP=0)
endif()
if(CRMAP_HAVE_OPENCV)
  target_include_directories(crmap_sensors SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
  target_compile_definitions(crmap_sensors PRIVATE CRMAP_HAVE_OPENCV=1)
else()
  target_compile_definitions(crmap_sensors PRIVATE CRMAP_HAVE_OPENCV=0)
endif()

# PCL for PLY reading and the PLY / PCD exports (src/pcl_io.cpp; without it those throw BackendError).
# Its headers carry Eigen members whose alignment follows the vector flags: the file that calls PCL is
# compiled for the baseline PCL was built for, whatever CRMAP_NATIVE_ARCH adds.
target_sources(crmap_sensors PRIVATE src/pcl_io.cpp)
if(CRMAP_HAVE_PCL)
  target_include_directories(crmap_sensors SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
  target_compile_definitions(crmap_sensors PRIVATE CRMAP_HAVE_PCL=1)
  if(CRMAP_NATIVE_ARCH AND CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64)$")  # AVX is x86's
    set_source_files_properties(src/pcl_io.cpp PROPERTIES COMPILE_OPTIONS "-mno-avx")
  endif()
else()
  target_compile_definitions(crmap_sensors PRIVATE CRMAP_HAVE_PCL=0)
endif()
