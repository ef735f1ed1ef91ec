#include "crmap/sensors/octomap_io.h"

#include "crmap/errors.h"

#if CRMAP_HAVE_OCTOMAP
#include <octomap/OcTree.h>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <sstream>
#include <vector>

#include "crmap/integrator.h"
#endif

namespace crmap {
namespace sensors {

#if CRMAP_HAVE_OCTOMAP

namespace {

constexpr int kKeyOffset = 32768;

}  // namespace

Map import_bt(const std::string& path, const BtImportOptions& options) {
    std::ifstream probe(path, std::ios::binary);
    if (!probe) throw IoError(path + ": cannot open for reading");
    std::string first;
    std::getline(probe, first);
    if (first.rfind("# Octomap OcTree binary file", 0) != 0)
        throw FormatError(path + ": byte 0: not an OctoMap binary tree (expected '# Octomap OcTree binary file')");
    probe.close();
    octomap::OcTree tree(0.1);
    {
        std::ifstream in(path, std::ios::binary);
        std::ostringstream octomap_log;
        // OctoMap reports failures on std::cerr and by its return value; keep its messages for the error.
        auto* old = std::cerr.rdbuf(octomap_log.rdbuf());
        const bool ok = tree.readBinary(in);
        std::cerr.rdbuf(old);
        if (!ok) throw FormatError(path + ": OctoMap could not read the tree: " + octomap_log.str());
    }
    auto make_options = [&](double mean) {
        MapOptions o;
        o.voxel_size_m = tree.getResolution();
        o.levels = options.levels;
        o.prior_mean = mean;
        o.prior_strength = options.evidence_strength;
        o.validate();
        return o;
    };
    // Beliefs of the two kinds of leaf: the discretised Beta of MapOptions' prior with OctoMap's
    // clamping probabilities as means.
    const Map occupied_model(make_options(tree.getClampingThresMax()));
    const Map free_model(make_options(tree.getClampingThresMin()));
    MapOptions out_options;
    out_options.voxel_size_m = tree.getResolution();
    out_options.levels = options.levels;
    Map map(out_options);
    std::vector<crmap::VoxelIndex> occ, fre;
    for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it) {
        const octomap::OcTreeKey key = it.getIndexKey();
        const int cells = 1 << (16 - int(it.getDepth()));
        auto& list = tree.isNodeOccupied(*it) ? occ : fre;
        for (int dx = 0; dx < cells; ++dx)
            for (int dy = 0; dy < cells; ++dy)
                for (int dz = 0; dz < cells; ++dz)
                    list.push_back({int(key[0]) - kKeyOffset + dx, int(key[1]) - kKeyOffset + dy, int(key[2]) - kKeyOffset + dz});
    }
    map.set_belief(occ, occupied_model.prior_belief().data());
    map.set_belief(fre, free_model.prior_belief().data());
    return map;
}

BtExportStats export_bt(const Map& map, const std::string& path) {
    octomap::OcTree tree(map.voxel_size_m());
    const float occ = octomap::logodds(tree.getClampingThresMax()), fre = octomap::logodds(tree.getClampingThresMin());
    BtExportStats stats;
    map.for_each_voxel([&](const VoxelView& v) {
        const VoxelState s = map.classify(v.belief, v.std, map.options().state);
        if (s == VoxelState::Unknown) {
            ++stats.unknown_skipped;
            return;
        }
        const long k[3] = {long(v.index.i) + kKeyOffset, long(v.index.j) + kKeyOffset, long(v.index.k) + kKeyOffset};
        if (k[0] < 0 || k[0] > 65535 || k[1] < 0 || k[1] > 65535 || k[2] < 0 || k[2] > 65535) {
            ++stats.out_of_range;
            return;
        }
        const octomap::OcTreeKey key{octomap::key_type(k[0]), octomap::key_type(k[1]), octomap::key_type(k[2])};
        tree.setNodeValue(key, s == VoxelState::Occupied ? occ : fre, true);
        ++(s == VoxelState::Occupied ? stats.occupied : stats.free);
    });
    tree.updateInnerOccupancy();
    tree.prune();
    const std::string tmp = path + ".tmp";
    {
        std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
        if (!out || !tree.writeBinary(out) || !out.flush()) {
            std::remove(tmp.c_str());
            throw IoError(path + ": cannot write " + tmp);
        }
    }
    if (std::rename(tmp.c_str(), path.c_str()) != 0) {
        std::remove(tmp.c_str());
        throw IoError(path + ": cannot rename " + tmp + " over it");
    }
    return stats;
}

#else

Map import_bt(const std::string&, const BtImportOptions&) {
    throw BackendError("import_bt: this build of crmap has no OctoMap support (install liboctomap-dev and rebuild)");
}

BtExportStats export_bt(const Map&, const std::string&) {
    throw BackendError("export_bt: this build of crmap has no OctoMap support (install liboctomap-dev and rebuild)");
}

#endif

}  // namespace sensors
}  // namespace crmap
