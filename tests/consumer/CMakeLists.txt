# A project outside crmap's tree that uses an installed crmap through find_package.
cmake_minimum_required(VERSION 3.18)
project(crmap_consumer LANGUAGES CXX)
find_package(crmap 0.1 REQUIRED)
add_executable(consumer main.cpp)
target_link_libraries(consumer PRIVATE crmap::crmap)
