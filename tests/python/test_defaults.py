"""Every default the Python side exposes is the C++ options structs' default.

The truth is crmap._crmap._cpp_defaults(): the fields of default-constructed C++ structs, read in C++
and not from any binding. What is checked against it is what a Python user gets:

- every keyword default in every signature pybind11 wrote for the extension's functions, methods and
  constructors (parsed from their docstrings), each of which must be listed below with the struct field
  it stands for (or with the reason no struct holds it), so that a new literal default fails too;
- the objects made with no arguments;
- the crmap package's own defaults that repeat a C++ one.
"""
import ast
import inspect
import re

import crmap
from crmap import _crmap, evaluation, transforms

CPP = _crmap._cpp_defaults()

# The struct field behind each keyword default, as a path into _cpp_defaults().
INTEGRATOR = ("IntegratorOptions",)
SAMPLING = ("PoseSamplingOptions",)
DEPTH = ("DepthImageOptions",)
MAP_ONE_CALL = {"backend": INTEGRATOR + ("backend",), "max_rays_per_batch": INTEGRATOR + ("max_rays_per_batch",)}
POSE = {"max_mean_error_rad": SAMPLING + ("max_mean_error_rad",), "max_samples": SAMPLING + ("max_samples",),
        "seed": SAMPLING + ("seed",)}
IMAGE = {"stride": DEPTH + ("stride",), "invalid": DEPTH + ("invalid",)}
SCENARIO = ("ScenarioOptions",)

EXPECTED = {
    "Map.__init__": {
        **{f: ("MapOptions", f) for f in ("voxel_size_m", "levels", "prior_mean", "prior_strength", "max_voxels",
                                          "storage", "compact_tolerance", "prior_free_path_m")},
        **{f: ("MapOptions", "state", f) for f in ("occupied_probability", "free_probability",
                                                   "unknown_std_fraction", "occupied_level")},
    },
    "Map.integrate_points": MAP_ONE_CALL,
    "Map.integrate_scan": {**MAP_ONE_CALL, **POSE, "pose_samples": INTEGRATOR + ("pose_samples",)},
    "Map.integrate_depth_image": {**MAP_ONE_CALL, **POSE, **IMAGE, "pose_samples": INTEGRATOR + ("pose_samples",)},
    "Map.integrate_disparity_image": {**MAP_ONE_CALL, **IMAGE},
    "Integrator.__init__": {f: INTEGRATOR + (f,) for f in ("backend", "max_rays_per_batch", "opencl_device",
                                                          "pose_samples", "frame_evidence_rays",
                                                          "interleave_batches")},
    "Integrator.integrate_scan": POSE,
    "Integrator.integrate_depth_image": {**POSE, **IMAGE},
    "Integrator.integrate_disparity_image": IMAGE,
    "Map.integrate_frame": {**MAP_ONE_CALL, "remove_veiling": ("FrameFilters", "remove_veiling")},
    "Integrator.integrate_frame": {"remove_veiling": ("FrameFilters", "remove_veiling")},
    "Dataset.__init__": {"stride": DEPTH + ("stride",), "middlebury_sgbm": ("DatasetSpec", "middlebury_sgbm"),
                         "origin_world": ("DatasetSpec", "cloud_origin_world")},
    "LidarModel.__init__": {f: ("LidarModel", f) for f in ("sigma_m", "max_range_m", "spurious_rate", "sigma_per_m")},
    "StereoModel.__init__": {f: ("StereoModel", f) for f in ("focal_px", "baseline_m", "sigma_disparity_px",
                                                            "max_range_m", "spurious_rate", "min_range_m")},
    "pose_sample_count": {"max_mean_error_rad": SAMPLING + ("max_mean_error_rad",),
                          "max_samples": SAMPLING + ("max_samples",)},
    "import_bt": {"levels": ("BtImportOptions", "levels")},
    "read_carmen": {"no_return_at_m": ("CarmenScan", "kNoReturnAtM"), "max_range_m": ("CarmenScan", "max_range_m")},
    "DeltaSender.__init__": {
        **{f: ("SenderOptions", f) for f in ("payload_bytes", "tag_bytes", "budget_bytes_per_s", "ageing_s",
                                             "session", "first_sequence", "session_packets", "max_owed_voxels")},
        **{f: ("SenderOptions", "codec", f) for f in ("code_bits", "max_abs_log_ratio")},
    },
    "DeltaReceiver.__init__": {f: ("ReceiverOptions", f) for f in ("tag_bytes", "window",
                                                                  "max_staged_factors", "max_staged_packets",
                                                                  "apply_chunk_factors", "retired_sessions")},
    "LossyChannel.__init__": {f: ("ChannelOptions", f) for f in ("loss", "burst_enter", "burst_exit", "repeats",
                                                                "duplicate", "max_delay_s", "rate_bytes_per_s", "seed",
                                                                "max_pending_packets", "max_pending_bytes")},
    "_run_scenario": {
        **{f: SCENARIO + (f,) for f in ("voxel_size_m", "sigma_voxels", "rounds", "seed", "slice_z_m")},
        "backend": SCENARIO + ("crm", "integrator", "backend"),
        "frame_evidence_rays": SCENARIO + ("crm", "integrator", "frame_evidence_rays"),
        "prior_mean": SCENARIO + ("crm", "map", "prior_mean"),
    },
}

# Keyword defaults that no options struct of the library holds, each with why. None defaults ("not
# given": the map's own thresholds, an exact pose) are not listed.
NOT_FROM_A_STRUCT = {
    ("Map.voxels", "with_belief"): "a switch of the binding: whether to copy the beliefs out",
    ("_run_scenario", "sweep"): "empty: one run of the scenario, not a sweep",
}


def truth(path):
    v = CPP
    for key in path:
        v = v[key]
    return v


# ---------------------------------------------------------------------------------------------------
# pybind11's signatures: "name(a: type, b: type = repr(default), ...) -> type" as a docstring's first line
# (one numbered line per overload).

def _split_top(text, sep):
    """text split at each `sep` outside brackets and quotes."""
    parts, depth, quote, start, i = [], 0, None, 0, 0
    while i < len(text):
        c = text[i]
        if quote:
            if c == "\\":
                i += 1
            elif c == quote:
                quote = None
        elif c in "'\"":
            quote = c
        elif c in "([{":
            depth += 1
        elif c in ")]}":
            depth -= 1
        elif depth == 0 and text.startswith(sep, i):
            parts.append(text[start:i])
            start = i + len(sep)
            i = start
            continue
        i += 1
    parts.append(text[start:])
    return parts


def _inside_parentheses(text):
    """What lies between text's opening parenthesis and the one that closes it (quotes respected)."""
    depth, quote = 0, None
    for i, c in enumerate(text):
        if quote:
            quote = None if c == quote else quote
        elif c in "'\"":
            quote = c
        elif c in "([{":
            depth += 1
        elif c in ")]}":
            depth -= 1
            if depth == 0:
                return text[1:i]
    raise AssertionError(f"unbalanced signature: {text!r}")


def signature_defaults(name, doc):
    """{parameter: default} of each signature of `name` in a pybind11 docstring (a list, one per overload)."""
    lines = doc.splitlines()
    heads = [ln for ln in lines if re.match(rf"^\d+\. {re.escape(name)}\(", ln)] if "Overloaded function." in doc else lines[:1]
    out = []
    for head in heads:
        head = re.sub(r"^\d+\. ", "", head)
        assert head.startswith(name + "("), f"not a pybind11 signature of {name}: {head!r}"
        inner = _inside_parentheses(head[len(name):])
        defaults = {}
        for param in _split_top(inner, ", ") if inner else []:
            pieces = _split_top(param, " = ")
            if len(pieces) == 2:
                defaults[pieces[0].split(":")[0].strip()] = ast.literal_eval(pieces[1])
        out.append(defaults)
    return out


def bound_callables():
    """(qualified name, docstring) of every function, method and constructor the extension binds."""
    for name, obj in vars(_crmap).items():
        doc = getattr(obj, "__doc__", None) or ""
        if isinstance(obj, type):
            for attr, raw in vars(obj).items():
                if isinstance(raw, property):
                    continue
                f = getattr(obj, attr)
                fdoc = getattr(f, "__doc__", None) or ""
                if fdoc.startswith(attr + "(") or f"1. {attr}(" in fdoc:
                    yield f"{name}.{attr}", attr, fdoc
        elif callable(obj) and (doc.startswith(name + "(") or f"1. {name}(" in doc):
            yield name, name, doc


def test_the_parser_reads_pybind11_signatures():
    doc = ("f(self: crmap._crmap.Map, xyz: numpy.ndarray[numpy.float32, 2], k: float = 0.03, s: str = 'a, b', "
           "n: int = 8, c: object = None, v: List[float] = []) -> Dict[str, int]\n\nText = 1.")
    assert signature_defaults("f", doc) == [{"k": 0.03, "s": "a, b", "n": 8, "c": None, "v": []}]


def test_every_keyword_default_of_the_bindings_is_the_cpp_default():
    seen = set()
    for qualified, name, doc in bound_callables():
        for defaults in signature_defaults(name, doc):
            for param, got in defaults.items():
                if got is None or (qualified, param) in NOT_FROM_A_STRUCT:
                    seen.add((qualified, param))
                    continue
                assert param in EXPECTED.get(qualified, {}), (
                    f"{qualified}({param}={got!r}): a default with no C++ struct field listed in test_defaults.py; "
                    "take it from the options struct (py::arg(...) = Options{}.field) and list it in EXPECTED")
                want = truth(EXPECTED[qualified][param])
                assert type(got) is type(want) and got == want, (
                    f"{qualified}({param}={got!r}) but the C++ default {'.'.join(EXPECTED[qualified][param])} is {want!r}")
                seen.add((qualified, param))
    listed = {(q, p) for q, params in EXPECTED.items() for p in params} | set(NOT_FROM_A_STRUCT)
    assert listed <= seen, f"listed but no such keyword default in the bindings: {sorted(listed - seen)}"


def test_objects_made_with_no_arguments_have_the_cpp_defaults():
    for cls in (crmap.LidarModel, crmap.StereoModel):
        obj = cls()
        for field, want in CPP[cls.__name__].items():
            assert getattr(obj, field) == want, f"{cls.__name__}().{field}"
    m = crmap.Map()
    for field in ("voxel_size_m", "levels", "storage", "compact_tolerance", "prior_free_path_m"):
        assert getattr(m, field) == CPP["MapOptions"][field], f"Map().{field}"
    integ = crmap.Integrator(m)
    assert integ.backend == CPP["IntegratorOptions"]["backend"]
    assert integ.frame_evidence_rays == CPP["IntegratorOptions"]["frame_evidence_rays"]
    assert integ.interleave_batches == CPP["IntegratorOptions"]["interleave_batches"]


def test_the_python_package_takes_its_defaults_from_the_cpp_structs():
    name = CPP["ScenarioOptions"]["name"]
    assert inspect.signature(evaluation.run).parameters["scenario"].default == name
    assert inspect.signature(evaluation.sweep).parameters["scenario"].default == name
    assert inspect.signature(evaluation.sweep).parameters["sigmas_voxels"].default == CPP["SweepOptions"]["sigmas_voxels"]
    assert transforms._MAX_ROTATION_DEVIATION == CPP["Pose"]["kMaxRotationDeviation"]
