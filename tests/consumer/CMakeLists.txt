# A project outside crmap's tree that uses an installed crmap: the C++ library through find_package (with
# the PCL adapters when crmap was built with PCL) and the Python module from the install prefix.
cmake_minimum_required(VERSION 3.18)
project(crmap_consumer LANGUAGES CXX)
find_package(crmap 0.1 REQUIRED OPTIONAL_COMPONENTS pcl)
add_executable(consumer main.cpp)
target_link_libraries(consumer PRIVATE crmap::crmap)
if(TARGET crmap::pcl)
  target_link_libraries(consumer PRIVATE crmap::pcl)
  target_compile_definitions(consumer PRIVATE CONSUMER_WITH_PCL=1)
else()
  message(STATUS "consumer: crmap was built without PCL; the pcl::PointCloud part is left out")
endif()

# The Python module as installed: <prefix>/lib/python3/dist-packages, the prefix being the folder above
# crmap_DIR (<prefix>/<libdir>/cmake/crmap) that holds include/crmap. Run once the consumer is built.
set(prefix "${crmap_DIR}")
foreach(_ RANGE 4)
  get_filename_component(prefix "${prefix}" DIRECTORY)
  if(EXISTS "${prefix}/include/crmap/map.h")
    break()
  endif()
endforeach()
set(site "${prefix}/lib/python3/dist-packages")
if(EXISTS "${site}/crmap/__init__.py")
  add_custom_target(python_consumer ALL
    COMMAND ${CMAKE_COMMAND} -E env PYTHONPATH=${site} /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/consumer.py
            ${site} ${CMAKE_CURRENT_BINARY_DIR}/python_map.vdb
    DEPENDS consumer VERBATIM)
else()
  message(STATUS "consumer: no Python module under ${site} (crmap built without Python); not run")
endif()
