# Cross-compiling crmap for arm64 (aarch64 Linux, e.g. a Jetson) on an x86-64 Debian host.
#
# The compiler is Debian's cross g++ (g++-aarch64-linux-gnu), which brings its own C and C++ runtime
# headers (/usr/aarch64-linux-gnu); every other dependency comes from an arm64 Debian sysroot,
# CRMAP_ARM64_SYSROOT (a CMake variable or the environment variable of that name). Programs the build
# runs for the target (gtest's test discovery, try_run) run under qemu-user with that sysroot.
# scripts/arm64-check makes the sysroot and uses this file:
#
#   cmake -S . -B build-arm64/build -DCMAKE_TOOLCHAIN_FILE=cmake/toolchain-aarch64-linux-gnu.cmake \
#         -DCRMAP_ARM64_SYSROOT=$PWD/build-arm64/sysroot

set(CMAKE_SYSTEM_NAME Linux)
set(CMAKE_SYSTEM_PROCESSOR aarch64)

if(NOT CRMAP_ARM64_SYSROOT)
  set(CRMAP_ARM64_SYSROOT "$ENV{CRMAP_ARM64_SYSROOT}")
endif()
if(NOT CRMAP_ARM64_SYSROOT OR NOT IS_DIRECTORY "${CRMAP_ARM64_SYSROOT}/usr/lib/aarch64-linux-gnu")
  message(FATAL_ERROR "toolchain-aarch64-linux-gnu: CRMAP_ARM64_SYSROOT ('${CRMAP_ARM64_SYSROOT}') is not an arm64 "
                      "Debian sysroot (no usr/lib/aarch64-linux-gnu); scripts/arm64-check makes one")
endif()
# try_compile projects read this file again: hand them the sysroot too.
list(APPEND CMAKE_TRY_COMPILE_PLATFORM_VARIABLES CRMAP_ARM64_SYSROOT)

set(CMAKE_C_COMPILER aarch64-linux-gnu-gcc)
set(CMAKE_CXX_COMPILER aarch64-linux-gnu-g++)
set(CMAKE_LIBRARY_ARCHITECTURE aarch64-linux-gnu)
set(CMAKE_SYSROOT "${CRMAP_ARM64_SYSROOT}")

# Libraries, headers and CMake packages from the sysroot only; programs (idlc, pkg-config) from the host.
set(CMAKE_FIND_ROOT_PATH "${CRMAP_ARM64_SYSROOT}")
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE ONLY)

# The linker resolves the dependencies of the sysroot's shared libraries (OpenVDB's Blosc, Imath ...)
# in the sysroot's multiarch directories.
foreach(dir lib/aarch64-linux-gnu usr/lib/aarch64-linux-gnu)
  string(APPEND CMAKE_EXE_LINKER_FLAGS_INIT " -Wl,-rpath-link,${CRMAP_ARM64_SYSROOT}/${dir}")
  string(APPEND CMAKE_SHARED_LINKER_FLAGS_INIT " -Wl,-rpath-link,${CRMAP_ARM64_SYSROOT}/${dir}")
endforeach()

# pkg-config (libsodium) reads the sysroot's .pc files and prefixes their paths with it.
set(ENV{PKG_CONFIG_SYSROOT_DIR} "${CRMAP_ARM64_SYSROOT}")
set(ENV{PKG_CONFIG_LIBDIR} "${CRMAP_ARM64_SYSROOT}/usr/lib/aarch64-linux-gnu/pkgconfig:${CRMAP_ARM64_SYSROOT}/usr/share/pkgconfig")
set(ENV{PKG_CONFIG_PATH} "")

# The top-level CMakeLists looks for Debian's FindOpenVDB.cmake on the host's paths; here it is in the sysroot.
list(APPEND CMAKE_MODULE_PATH "${CRMAP_ARM64_SYSROOT}/usr/lib/aarch64-linux-gnu/cmake/OpenVDB")

# Target programs run during the build (gtest_discover_tests) run under user-mode emulation.
find_program(CRMAP_QEMU_AARCH64 NAMES qemu-aarch64-static qemu-aarch64 NO_CMAKE_FIND_ROOT_PATH)
if(CRMAP_QEMU_AARCH64)
  set(CMAKE_CROSSCOMPILING_EMULATOR "${CRMAP_QEMU_AARCH64};-L;${CRMAP_ARM64_SYSROOT}")
endif()
