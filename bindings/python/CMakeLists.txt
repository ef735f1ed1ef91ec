# The Python module `crmap` (a package wrapping the _crmap extension), built for CRMAP_PYTHON_EXECUTABLE
# (Debian's /usr/bin/python3 by default) into build/python/crmap.
set(Python3_EXECUTABLE ${CRMAP_PYTHON_EXECUTABLE})
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)
find_package(pybind11 CONFIG REQUIRED)
pybind11_add_module(_crmap MODULE _crmap.cpp)
target_link_libraries(_crmap PRIVATE crmap crmap_flags)
set(CRMAP_PYTHON_DIR ${PROJECT_BINARY_DIR}/python/crmap)
set_target_properties(_crmap PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${CRMAP_PYTHON_DIR})
configure_file(crmap/__init__.py ${CRMAP_PYTHON_DIR}/__init__.py COPYONLY)
