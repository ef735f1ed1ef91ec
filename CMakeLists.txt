cmake_minimum_required(VERSION 3.18)
project(crmap VERSION 0.1.0 DESCRIPTION "Confidence-rich 3D mapping on OpenVDB" LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(CRMAP_BUILD_APPS "Build the crmap command-line tool" ON)
option(CRMAP_BUILD_TESTS "Build the tests" ON)
option(CRMAP_BUILD_BENCH "Build the Google Benchmark micro-benchmarks (needs libbenchmark-dev)" ON)
option(CRMAP_BUILD_PYTHON "Build the Python module (needs pybind11 and NumPy)" ON)
option(CRMAP_WITH_OPENCL "Build the opencl backend when OpenCL headers and an ICD loader are found" ON)
option(CRMAP_BUILD_FUZZERS "Build the libFuzzer targets (clang; instruments the library with ASan and UBSan)" OFF)
option(CRMAP_SANITIZE "Build everything with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(CRMAP_NATIVE_ARCH "Compile for this machine's CPU (-march=native); results are identical either way" OFF)
set(CRMAP_PYTHON_EXECUTABLE "/usr/bin/python3" CACHE FILEPATH "Python interpreter the bindings are built for")

set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
set(CMAKE_LIBRARY_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/lib)
set(CMAKE_ARCHIVE_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/lib)

include(GNUInstallDirs)

# Flags for crmap's own code: warnings are errors; no floating-point contraction, so that the host
# compiles kernels/crm_math.h exactly as written, as the OpenCL side does (crm.md §4).
add_library(crmap_flags INTERFACE)
target_compile_options(crmap_flags INTERFACE -Wall -Wextra -Wpedantic -Werror -Wno-psabi -ffp-contract=off)
if(CRMAP_NATIVE_ARCH)
  target_compile_options(crmap_flags INTERFACE -march=native)
endif()
if(CRMAP_BUILD_FUZZERS)
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
elseif(CRMAP_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

# PCL (Debian libpcl-dev): the pcl::PointCloud adapters (sensors/include/crmap/sensors/pcl.h), PLY
# reading and the PLY / PCD map exports, through pcl::io. Found before OpenVDB: PCL's VTK loads TBB's
# own CMake package, which refuses to load after OpenVDB's FindTBB has defined some of its targets.
option(CRMAP_WITH_PCL "Use PCL (libpcl-dev) for PLY reading, PLY/PCD map export and the pcl::PointCloud adapters" ON)
set(CRMAP_HAVE_PCL OFF)
if(CRMAP_WITH_PCL)
  find_package(PCL QUIET COMPONENTS common io)
  if(PCL_FOUND)
    set(CRMAP_HAVE_PCL ON)
  else()
    message(STATUS "crmap: PCL not found: no PLY reading, no PLY/PCD export (crmap export says so)")
  endif()
endif()

# OpenVDB ships a find module in its CMake directory on Debian.
foreach(dir /usr/lib/${CMAKE_LIBRARY_ARCHITECTURE}/cmake/OpenVDB /usr/lib/cmake/OpenVDB /usr/local/lib/cmake/OpenVDB)
  if(EXISTS ${dir}/FindOpenVDB.cmake)
    list(APPEND CMAKE_MODULE_PATH ${dir})
  endif()
endforeach()
find_package(OpenVDB REQUIRED)
find_package(TBB REQUIRED)
find_package(ZLIB REQUIRED)
find_package(zstd CONFIG REQUIRED)  # the belief section of map files
find_package(BZip2 REQUIRED)
set(CRMAP_HAVE_OPENCL OFF)
if(CRMAP_WITH_OPENCL)
  find_package(OpenCL)
  if(OpenCL_FOUND)
    set(CRMAP_HAVE_OPENCL ON)
  else()
    message(STATUS "crmap: OpenCL not found; the opencl backend will report that it is unavailable")
  endif()
endif()

option(CRMAP_WITH_OCTOMAP "Use OctoMap (liboctomap-dev) for .bt import/export and as the benchmark peer" ON)
option(CRMAP_WITH_OPENCV "Use OpenCV's StereoSGBM (libopencv-calib3d-dev) for the stereo matcher" ON)
set(CRMAP_HAVE_OCTOMAP OFF)
if(CRMAP_WITH_OCTOMAP)
  find_package(octomap CONFIG QUIET)
  if(octomap_FOUND)
    set(CRMAP_HAVE_OCTOMAP ON)
  else()
    message(STATUS "crmap: OctoMap not found: no .bt import/export, crmap bench skips it")
  endif()
endif()
set(CRMAP_HAVE_OPENCV OFF)
if(CRMAP_WITH_OPENCV)
  find_package(OpenCV QUIET COMPONENTS core imgproc calib3d)
  if(NOT OpenCV_FOUND)
    # Debian's per-module packages (libopencv-calib3d-dev ...) ship no CMake config: find them directly.
    find_path(CRMAP_OPENCV_INCLUDE opencv2/calib3d.hpp PATH_SUFFIXES opencv4)
    find_library(CRMAP_OPENCV_CALIB3D opencv_calib3d)
    find_library(CRMAP_OPENCV_IMGPROC opencv_imgproc)
    find_library(CRMAP_OPENCV_CORE opencv_core)
    if(CRMAP_OPENCV_INCLUDE AND CRMAP_OPENCV_CALIB3D AND CRMAP_OPENCV_IMGPROC AND CRMAP_OPENCV_CORE)
      set(OpenCV_FOUND ON)
      set(OpenCV_INCLUDE_DIRS ${CRMAP_OPENCV_INCLUDE})
      set(OpenCV_LIBS ${CRMAP_OPENCV_CALIB3D} ${CRMAP_OPENCV_IMGPROC} ${CRMAP_OPENCV_CORE})
    endif()
  endif()
  if(OpenCV_FOUND)
    set(CRMAP_HAVE_OPENCV ON)
  else()
    message(STATUS "crmap: OpenCV not found: no SGBM stereo matcher")
  endif()
endif()

find_package(PNG REQUIRED)  # the PNG reader (sensors)
# Eigen: the engine's linear algebra and, through crmap/eigen.h, types its API accepts (a public dependency).
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
add_subdirectory(kernels)
add_subdirectory(engine)
add_subdirectory(sensors)

# The library users link: engine and sensors in one shared object.
add_library(crmap SHARED $<TARGET_OBJECTS:crmap_engine> $<TARGET_OBJECTS:crmap_sensors>)
add_library(crmap::crmap ALIAS crmap)
target_link_libraries(crmap PUBLIC Eigen3::Eigen)  # crmap/eigen.h and crmap/sensors/eigen.h include Eigen
target_link_libraries(crmap PUBLIC crmap_kernels PRIVATE OpenVDB::openvdb TBB::tbb ZLIB::ZLIB zstd::libzstd_shared BZip2::BZip2 PNG::PNG)
if(OpenVDB_USES_BLOSC)
  target_link_libraries(crmap PRIVATE Blosc::blosc)  # the map-file check (engine/src/vdb_check.cpp)
endif()
if(CRMAP_HAVE_OPENCL)
  target_link_libraries(crmap PRIVATE OpenCL::OpenCL)
endif()
if(CRMAP_HAVE_OCTOMAP)
  target_link_libraries(crmap PRIVATE ${OCTOMAP_LIBRARIES})
endif()
if(CRMAP_HAVE_OPENCV)
  target_link_libraries(crmap PRIVATE ${OpenCV_LIBS})
endif()
if(CRMAP_HAVE_PCL)
  # The two PCL libraries crmap calls, by file: the pcl_io target's interface lists all of VTK, OpenNI
  # and Qt (and VTK::mpi needs an MPI_C this C++ project does not look for).
  target_link_libraries(crmap PRIVATE $<TARGET_FILE:pcl_io> $<TARGET_FILE:pcl_common>)
endif()
target_include_directories(crmap PUBLIC
  $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}/engine/include>
  $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}/sensors/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
set_target_properties(crmap PROPERTIES VERSION ${PROJECT_VERSION} SOVERSION ${PROJECT_VERSION_MAJOR}.${PROJECT_VERSION_MINOR})

add_subdirectory(eval)
add_subdirectory(exchange)
# The harness library (bench, divergence, exchange simulation) and, with CRMAP_BUILD_BENCH, the
# micro-benchmarks.
add_subdirectory(bench)

if(CRMAP_BUILD_APPS)
  add_subdirectory(apps)
endif()
if(CRMAP_BUILD_PYTHON)
  add_subdirectory(bindings/python)
endif()
if(CRMAP_BUILD_FUZZERS)
  add_subdirectory(fuzz)
endif()
if(CRMAP_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()

# --- install: headers, the shared library, a CMake package and a pkg-config file ---
install(DIRECTORY engine/include/crmap sensors/include/crmap kernels/include/crmap eval/include/crmap exchange/include/crmap
                  bench/include/crmap
        DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(TARGETS crmap crmap_kernels crmap_eval crmap_exchange crmap_bench EXPORT crmapTargets
        LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
        ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
        RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
install(EXPORT crmapTargets NAMESPACE crmap:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/crmap)
include(CMakePackageConfigHelpers)
configure_package_config_file(cmake/crmapConfig.cmake.in ${PROJECT_BINARY_DIR}/crmapConfig.cmake
                              INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/crmap)
write_basic_package_version_file(${PROJECT_BINARY_DIR}/crmapConfigVersion.cmake COMPATIBILITY SameMinorVersion)
install(FILES ${PROJECT_BINARY_DIR}/crmapConfig.cmake ${PROJECT_BINARY_DIR}/crmapConfigVersion.cmake
        DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/crmap)
configure_file(cmake/crmap.pc.in ${PROJECT_BINARY_DIR}/crmap.pc @ONLY)
install(FILES ${PROJECT_BINARY_DIR}/crmap.pc DESTINATION ${CMAKE_INSTALL_LIBDIR}/pkgconfig)
