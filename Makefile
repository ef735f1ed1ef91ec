# The two quick-start commands: `make demo` (map the real LiDAR data) and `make test` (every test).
# Both install their Debian packages first (scripts/install-deps) and build into build/.
BUILD ?= build
PYTHON ?= /usr/bin/python3
JOBS ?= $(shell nproc)
CMAKE_ARGS ?=

.PHONY: all deps configure build test demo clean

all: build

deps:
	scripts/install-deps

configure: deps
	cmake -S . -B $(BUILD) -DCMAKE_BUILD_TYPE=Release -DCRMAP_NATIVE_ARCH=ON \
	  -DCRMAP_PYTHON_EXECUTABLE=$(PYTHON) $(CMAKE_ARGS)

build: configure
	cmake --build $(BUILD) -j$(JOBS)

test: build
	cd $(BUILD) && ctest --output-on-failure -j$(JOBS)

demo: build
	$(BUILD)/bin/crmap demo --out $(BUILD)/demo

clean:
	rm -rf $(BUILD)
