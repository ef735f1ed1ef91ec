"""The installed Python module, imported from the install prefix (not the build tree): maps a wall, checks
the wall is occupied and the space before it free, and that a saved map loads back identical."""
import os
import sys

import numpy as np

site, map_path = sys.argv[1], sys.argv[2]
import crmap  # noqa: E402

here = os.path.realpath(crmap.__file__)
assert here.startswith(os.path.realpath(site) + os.sep), f"crmap imported from {here}, not from {site}"
m = crmap.Map(voxel_size_m=0.1)
lidar = crmap.LidarModel(sigma_m=0.01)
a, b = np.meshgrid(np.linspace(-0.2, 0.2, 41), np.linspace(-0.2, 0.2, 41))
wall = np.stack([np.full(a.size, 2.05), a.ravel(), b.ravel()], axis=1)
for _ in range(30):
    m.integrate_points(wall, np.zeros(3), lidar)
probe = np.array([[2.1, 0.0, 0.0], [1.0, 0.0, 0.0]])
assert (m.state(probe) == [crmap.OCCUPIED, crmap.FREE]).all(), m.state(probe)
m.save(map_path)
back = crmap.Map.load(map_path)
assert back.num_voxels == m.num_voxels and np.array_equal(back.mean(probe), m.mean(probe))
print(f"python consumer: crmap from {os.path.dirname(here)}, {m.num_voxels} voxels, wall occupied, free space free")
