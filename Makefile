# The two quick-start commands: `make demo` (map the real LiDAR data) and `make test` (every test).
# Both install their Debian packages first (scripts/install-deps) and build into build/.
BUILD ?= build
PYTHON ?= /usr/bin/python3
JOBS ?= $(shell nproc)
CMAKE_ARGS ?=
# The main build's compiler. Clang 14's code maps the HKU keyframes about 10 % faster than GCC 12's, to
# the same bits (docs/performance.md, "Compiler"); test-minimal and the sanitizer builds use the
# system's default compiler (GCC), so both compilers build and pass the suite. Set CRMAP_CC=gcc
# CRMAP_CXX=g++ for a GCC build (CMake then configures the build folder anew).
CRMAP_CC ?= clang
CRMAP_CXX ?= clang++

.PHONY: all deps configure build test test-minimal demo sanitize tsan fuzz check-all clean

all: build

deps:
	scripts/install-deps

configure: deps
	cmake -S . -B $(BUILD) -DCMAKE_BUILD_TYPE=Release -DCRMAP_NATIVE_ARCH=ON \
	  -DCMAKE_C_COMPILER=$(CRMAP_CC) -DCMAKE_CXX_COMPILER=$(CRMAP_CXX) -DCRMAP_PYTHON_EXECUTABLE=$(PYTHON) $(CMAKE_ARGS)

build: configure
	cmake --build $(BUILD) -j$(JOBS)

test: build
	cd $(BUILD) && ctest --output-on-failure -j$(JOBS)

demo: build
	$(BUILD)/bin/crmap demo --out $(BUILD)/demo

# The build without any optional peer (PCL, OpenCV, OctoMap, OpenCL) and without the benchmarks, the
# tool and the Python module included: every test must pass there too, or skip saying which peer it
# lacks (the tests ask the library: the BackendError a missing peer's call raises).
MINIMAL_CMAKE = -DCMAKE_BUILD_TYPE=Release -DCRMAP_WITH_PCL=OFF -DCRMAP_WITH_OPENCV=OFF -DCRMAP_WITH_OCTOMAP=OFF -DCRMAP_WITH_OPENCL=OFF \
  -DCRMAP_BUILD_BENCH=OFF -DCRMAP_BUILD_APPS=ON -DCRMAP_BUILD_PYTHON=ON
test-minimal: deps
	cmake -S . -B build-minimal $(MINIMAL_CMAKE) -DCRMAP_PYTHON_EXECUTABLE=$(PYTHON)
	cmake --build build-minimal -j$(JOBS)
	cd build-minimal && ctest --output-on-failure -j$(JOBS)

# The C++ test suite under AddressSanitizer + UndefinedBehaviorSanitizer (LeakSanitizer included).
SANITIZER_CMAKE = -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCRMAP_BUILD_PYTHON=OFF -DCRMAP_BUILD_BENCH=OFF \
  -DCRMAP_BUILD_APPS=OFF -DCRMAP_WITH_OPENCL=OFF -DCRMAP_WITH_OPENCV=OFF
sanitize: deps
	cmake -S . -B build-asan $(SANITIZER_CMAKE) -DCRMAP_SANITIZE=ON
	cmake --build build-asan -j$(JOBS) --target crmap_tests
	cd build-asan && ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1 \
	  ./bin/crmap_tests --gtest_brief=1

# The concurrency tests under ThreadSanitizer. Without PCL: Debian's libpcl_io pulls in OpenNI2, whose
# start-up code unlocks a mutex it never locked, which TSan reports before any test runs.
tsan: deps
	cmake -S . -B build-tsan $(SANITIZER_CMAKE) -DCRMAP_WITH_PCL=OFF -DCMAKE_CXX_FLAGS=-fsanitize=thread \
	  -DCMAKE_EXE_LINKER_FLAGS=-fsanitize=thread -DCMAKE_SHARED_LINKER_FLAGS=-fsanitize=thread
	cmake --build build-tsan -j$(JOBS) --target crmap_tests
	cd build-tsan && TSAN_OPTIONS=halt_on_error=1 ./bin/crmap_tests --gtest_filter='Concurrency.*'

# libFuzzer targets for every parser (clang), FUZZ_SECONDS each.
fuzz: deps
	scripts/fuzz

clean:
	rm -rf $(BUILD) build-minimal build-asan build-tsan build-fuzz

# The C++ test suite of the minimal configuration, cross-compiled for arm64 (Jetson-class CPUs) against
# an arm64 Debian sysroot and run under qemu-aarch64: correctness only, never timings (docs/arm64.md).
# Not part of `make test` or CI. CRMAP_ARM64_DIR (default build-arm64) holds the sysroot and the build.
.PHONY: arm64-check
arm64-check:
	JOBS=$(JOBS) scripts/arm64-check
