// Python bindings of crmap (the `_crmap` extension behind the `crmap` package). One file per layer of the
// library binds it (bind_<layer>.cpp, declared in bind.h, which also says what they share: argument
// conversion, error translation, the map lock of the threading contract); this module binds them in
// layer order, so that a signature names each argument's Python class.
#include "bind.h"

PYBIND11_MODULE(_crmap, m) {
    m.doc() = "crmap: confidence-rich 3D mapping on OpenVDB (C++ core bindings)";
    m.attr("__version__") = "0.1.0";
    crmap_py::bind_errors(m);    // crmap.Error and its subclasses (bind_common.cpp)
    crmap_py::bind_engine(m);    // Map, Integrator, IntegrationStats, voxel states
    crmap_py::bind_sensors(m);   // sensor models, stereo, filters, the integrate_* frontends
    crmap_py::bind_io(m);        // readers and writers of files and data sets
    crmap_py::bind_eval(m);      // the evaluation suite (crmap.evaluation)
    crmap_py::bind_exchange(m);  // DeltaSender, DeltaReceiver, LossyChannel (bind_exchange.cpp)
    crmap_py::bind_defaults(m);  // _cpp_defaults(): the C++ options structs' defaults
    crmap_py::refuse_unconstructed_objects(m);  // last: it guards every class bound above
}
