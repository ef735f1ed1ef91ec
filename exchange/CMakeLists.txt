# Map deltas between robots (issue 6): factor codes, packets, sender, receiver, a lossy link. Links to
# the engine's public API and libsodium (the team MAC).
find_package(PkgConfig REQUIRED)
pkg_check_modules(SODIUM REQUIRED IMPORTED_TARGET GLOBAL libsodium)
add_library(crmap_exchange SHARED src/delta.cpp src/channel.cpp src/udp.cpp)
add_library(crmap::exchange ALIAS crmap_exchange)
target_include_directories(crmap_exchange PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
                                                 $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(crmap_exchange PUBLIC crmap PRIVATE crmap_flags PkgConfig::SODIUM)
set_target_properties(crmap_exchange PROPERTIES VERSION ${PROJECT_VERSION} SOVERSION ${PROJECT_VERSION_MAJOR}.${PROJECT_VERSION_MINOR})
