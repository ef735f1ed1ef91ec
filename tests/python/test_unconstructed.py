"""Objects whose __init__ never ran (made by cls.__new__(cls) alone, or whose __init__ raised) hold no
C++ value: every use of one raises TypeError naming its class, instead of running on uninitialised
memory (which crashed the interpreter, hung on a garbage lock or read garbage before)."""
import copy
import pickle

import numpy as np
import pytest

import crmap
import crmap._crmap as core


def bound_classes():
    return [t for t in vars(core).values() if isinstance(t, type) and not issubclass(t, BaseException)]


def refuses(call, cls_name):
    with pytest.raises(TypeError, match=rf"crmap\.{cls_name} object used before its __init__ ran"):
        call()


@pytest.mark.parametrize("cls", bound_classes(), ids=lambda t: t.__name__)
def test_every_property_and_repr_refuses(cls):
    obj = cls.__new__(cls)
    properties = [name for name, attr in vars(cls).items() if isinstance(attr, property)]
    for name in properties:
        refuses(lambda: getattr(obj, name), cls.__name__)
    if "__repr__" in vars(cls):
        refuses(lambda: repr(obj), cls.__name__)
    if "__len__" in vars(cls):
        refuses(lambda: len(obj), cls.__name__)


def test_methods_with_valid_arguments_refuse(tmp_path):
    points = np.array([[2.0, 0.0, 0.0], [2.0, 0.1, 0.0]])
    lidar = crmap.LidarModel()
    m = crmap.Map.__new__(crmap.Map)
    refuses(lambda: m.mean(np.zeros((1, 3))), "Map")
    refuses(lambda: m.save(str(tmp_path / "map.vdb")), "Map")
    assert not (tmp_path / "map.vdb").exists()
    refuses(lambda: m.integrate_points(points, [0.0, 0.0, 0.0], lidar), "Map")
    # An integrator is refused an unconstructed map, and an unconstructed integrator refuses to integrate.
    refuses(lambda: crmap.Integrator(m), "Map")
    integrator = crmap.Integrator.__new__(crmap.Integrator)
    refuses(lambda: integrator.integrate_points(points, [0.0, 0.0, 0.0], lidar), "Integrator")
    channel = crmap.LossyChannel.__new__(crmap.LossyChannel)
    refuses(lambda: channel.receive(now_s=0.0), "LossyChannel")
    # As an argument, too: a real map does not take an unconstructed model.
    refuses(lambda: crmap.Map().integrate_points(points, [0.0, 0.0, 0.0], crmap.LidarModel.__new__(crmap.LidarModel)),
            "LidarModel")


def test_an_init_that_raised_leaves_an_object_that_refuses():
    m = crmap.Map.__new__(crmap.Map)
    with pytest.raises(crmap.ConfigError):
        m.__init__(voxel_size_m=-1.0)
    refuses(lambda: m.mean(np.zeros((1, 3))), "Map")


def test_constructed_objects_copy_and_pickle_as_before():
    # Unpickling and copying make the object by __new__ and fill it by __setstate__, which constructs it.
    lidar = crmap.LidarModel(sigma_m=0.05, max_range_m=12.0)
    for clone in (copy.copy(lidar), copy.deepcopy(lidar), pickle.loads(pickle.dumps(lidar))):
        assert (clone.sigma_m, clone.max_range_m) == (0.05, 12.0)
    m = crmap.Map(voxel_size_m=0.2)
    m.integrate_points(np.array([[2.0, 0.0, 0.0]]), [0.0, 0.0, 0.0], crmap.LidarModel())
    c = copy.deepcopy(m)
    assert c.num_voxels == m.num_voxels and c.voxel_size_m == 0.2
