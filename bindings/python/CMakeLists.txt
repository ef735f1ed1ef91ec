# The Python module `crmap` (a package wrapping the _crmap extension), built for CRMAP_PYTHON_EXECUTABLE
# (Debian's /usr/bin/python3 by default) into build/python/crmap.
# Optional: without pybind11, NumPy or the Python headers the module is skipped and the rest builds.
set(Python3_EXECUTABLE ${CRMAP_PYTHON_EXECUTABLE})
find_package(Python3 COMPONENTS Interpreter Development.Module NumPy)
find_package(pybind11 CONFIG QUIET)
if(NOT Python3_FOUND OR NOT Python3_NumPy_FOUND OR NOT pybind11_FOUND)
  message(STATUS "crmap: Python module not built (need ${CRMAP_PYTHON_EXECUTABLE} with NumPy, its headers and pybind11)")
  set(CRMAP_HAVE_PYTHON OFF PARENT_SCOPE)
  return()
endif()
set(CRMAP_HAVE_PYTHON ON PARENT_SCOPE)
# One file per layer (bind.h declares them); _crmap.cpp binds them in layer order.
pybind11_add_module(_crmap MODULE _crmap.cpp bind_common.cpp bind_engine.cpp bind_sensors.cpp bind_io.cpp bind_eval.cpp
                    bind_exchange.cpp bind_defaults.cpp)
target_link_libraries(_crmap PRIVATE crmap crmap_eval crmap_exchange crmap_flags)
set(CRMAP_PYTHON_DIR ${PROJECT_BINARY_DIR}/python/crmap)
set_target_properties(_crmap PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${CRMAP_PYTHON_DIR})
configure_file(crmap/__init__.py ${CRMAP_PYTHON_DIR}/__init__.py COPYONLY)
configure_file(crmap/evaluation.py ${CRMAP_PYTHON_DIR}/evaluation.py COPYONLY)
configure_file(crmap/plots.py ${CRMAP_PYTHON_DIR}/plots.py COPYONLY)
configure_file(crmap/prior_sweep.py ${CRMAP_PYTHON_DIR}/prior_sweep.py COPYONLY)
configure_file(crmap/transforms.py ${CRMAP_PYTHON_DIR}/transforms.py COPYONLY)

# Installed where Debian's /usr/bin/python3 looks under a prefix: <prefix>/lib/python3/dist-packages
# (on sys.path for the prefix /usr; for another prefix, PYTHONPATH=<prefix>/lib/python3/dist-packages).
# The extension finds libcrmap, libcrmap_eval and libcrmap_exchange in the prefix's library folder through a relative RPATH.
set(CRMAP_PYTHON_INSTALL_DIR "lib/python3/dist-packages" CACHE STRING "Where the Python package is installed, relative to the prefix")
file(RELATIVE_PATH CRMAP_PYTHON_TO_LIBDIR /${CRMAP_PYTHON_INSTALL_DIR}/crmap /${CMAKE_INSTALL_LIBDIR})
set_target_properties(_crmap PROPERTIES INSTALL_RPATH "$ORIGIN/${CRMAP_PYTHON_TO_LIBDIR}")
install(TARGETS _crmap LIBRARY DESTINATION ${CRMAP_PYTHON_INSTALL_DIR}/crmap)
install(FILES crmap/__init__.py crmap/evaluation.py crmap/plots.py crmap/prior_sweep.py crmap/transforms.py
        DESTINATION ${CRMAP_PYTHON_INSTALL_DIR}/crmap)
