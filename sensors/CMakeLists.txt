# Forward models, frontends, readers and simulated sensors. Links down to the engine.
add_library(crmap_sensors OBJECT
  src/hku.cpp
  src/lidar.cpp
  src/pcd.cpp
  src/scene.cpp)
target_include_directories(crmap_sensors
  PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(crmap_sensors PUBLIC crmap_engine PRIVATE crmap_flags)
