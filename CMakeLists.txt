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

# OpenVDB ships a find module in its CMake directory on Debian.
foreach(dir /usr/lib/${CMAKE_LIBRARY_ARCHITECTURE}/cmake/OpenVDB /usr/lib/cmake/OpenVDB /usr/local/lib/cmake/OpenVDB)
  if(EXISTS ${dir}/FindOpenVDB.cmake)
    list(APPEND CMAKE_MODULE_PATH ${dir})
  endif()
endforeach()
find_package(OpenVDB REQUIRED)
find_package(TBB REQUIRED)
set(CRMAP_HAVE_OPENCL OFF)
if(CRMAP_WITH_OPENCL)
  find_package(OpenCL)
  if(OpenCL_FOUND)
    set(CRMAP_HAVE_OPENCL ON)
  else()
    message(STATUS "crmap: OpenCL not found; the opencl backend will report that it is unavailable")
  endif()
endif()

add_subdirectory(kernels)
add_subdirectory(engine)
add_subdirectory(sensors)

# The library users link: engine and sensors in one shared object.
add_library(crmap SHARED $<TARGET_OBJECTS:crmap_engine> $<TARGET_OBJECTS:crmap_sensors>)
add_library(crmap::crmap ALIAS crmap)
target_link_libraries(crmap PUBLIC crmap_kernels PRIVATE OpenVDB::openvdb TBB::tbb)
if(CRMAP_HAVE_OPENCL)
  target_link_libraries(crmap PRIVATE OpenCL::OpenCL)
endif()
target_include_directories(crmap PUBLIC
  $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}/engine/include>
  $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}/sensors/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
set_target_properties(crmap PROPERTIES VERSION ${PROJECT_VERSION} SOVERSION ${PROJECT_VERSION_MAJOR}.${PROJECT_VERSION_MINOR})

if(CRMAP_BUILD_APPS)
  add_subdirectory(apps)
endif()
if(CRMAP_BUILD_PYTHON)
  add_subdirectory(bindings/python)
endif()
if(CRMAP_BUILD_BENCH)
  add_subdirectory(bench)
endif()
if(CRMAP_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()

# --- install: headers, the shared library, a CMake package and a pkg-config file ---
install(DIRECTORY engine/include/crmap sensors/include/crmap kernels/include/crmap
        DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(TARGETS crmap crmap_kernels EXPORT crmapTargets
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
