#include "crmap/sensors/octomap_io.h"

#include "crmap/errors.h"

#if CRMAP_HAVE_OCTOMAP
#include <octomap/OcTree.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <sstream>
#include <vector>

#include "crmap/integrator.h"
#include "text_parse.h"
#endif

namespace crmap {
namespace sensors {

#if CRMAP_HAVE_OCTOMAP

namespace {

constexpr int kKeyOffset = 32768;

// OctoMap's binary file of a tree whose values are already at the clamping thresholds and pruned (what
// OcTree::writeBinary makes of it), byte for byte: the header as AbstractOccupancyOcTree::writeBinaryConst
// writes it, then the tree's own writeBinaryData. Not writeBinary itself, which also prints " done." on
// stderr (Debian's liboctomap is built with its debug output on), and the library never prints.
struct BtWriter : octomap::OcTree {
    static bool write(const octomap::OcTree& tree, std::ostream& out) {
        out << binaryFileHeader << "\n# (feel free to add / change comments, but leave the first line as it is!)\n#\n";
        out << "id " << tree.getTreeType() << std::endl;
        out << "size " << tree.size() << std::endl;
        out << "res " << tree.getResolution() << std::endl;
        out << "data" << std::endl;
        tree.writeBinaryData(out);
        return bool(out);
    }
};

constexpr int kTreeDepth = 16;

// Walks the .bt node stream as OctoMap's reader will (depth first; per inner node two bytes holding
// 2 bits per child: 00 none, 01 / 10 a leaf, 11 a child with children), with the depth bounded by the
// tree's 16 levels and every byte checked, and compares the node count with the header's size.
// OctoMap's own reader recurses as deep as the stream says and trusts it (fuzz_bt overflowed its
// stack), so no stream reaches it unchecked.
void validate_bt(const std::string& b, const std::string& path) {
    std::size_t pos = 0;
    auto line = [&]() {
        const std::size_t eol = b.find('\n', pos);
        if (eol == std::string::npos) throw FormatError(path + ": byte " + std::to_string(pos) + ": header ends before 'data'");
        std::string l = b.substr(pos, eol - pos);
        pos = eol + 1;
        if (!l.empty() && l.back() == '\r') l.pop_back();
        return l;
    };
    if (line().rfind("# Octomap OcTree binary file", 0) != 0)
        throw FormatError(path + ": byte 0: not an OctoMap binary tree (expected '# Octomap OcTree binary file')");
    long long size = -1;
    bool have_res = false;
    for (;;) {
        const std::size_t at = pos;
        const std::string l = line();
        if (l.empty() || l[0] == '#') continue;
        if (l == "data") break;
        if (l.rfind("size ", 0) == 0) {
            char* end = nullptr;
            size = std::strtoll(l.c_str() + 5, &end, 10);
            if (*end || size < 0) throw FormatError(path + ": byte " + std::to_string(at) + ": invalid size");
        } else if (l.rfind("res ", 0) == 0) {
            char* end = nullptr;
            const double r = std::strtod(l.c_str() + 4, &end);
            if (*end || !(r > 0.0 && std::isfinite(r))) throw FormatError(path + ": byte " + std::to_string(at) + ": invalid res");
            have_res = true;
        } else if (l.rfind("id ", 0) == 0) {
            if (l != "id OcTree") throw FormatError(path + ": byte " + std::to_string(at) + ": '" + detail::quoted_text(l) + "' (only OcTree is supported)");
        } else {
            throw FormatError(path + ": byte " + std::to_string(at) + ": unknown header line '" + detail::quoted_text(l) + "'");
        }
    }
    if (size < 0 || !have_res) throw FormatError(path + ": header needs size and res");
    if (size == 0) return;
    // Depth-first walk with an explicit stack of (inner children still to read, depth of the node).
    long long nodes = 1;
    std::vector<std::pair<int, int>> stack;
    auto read_node = [&](int depth) {
        if (pos + 2 > b.size()) throw FormatError(path + ": byte " + std::to_string(pos) + ": node stream ends early");
        int inner = 0;
        for (int k = 0; k < 2; ++k) {
            const auto byte = static_cast<unsigned char>(b[pos + std::size_t(k)]);
            for (int c = 0; c < 4; ++c) {
                const int bits = (byte >> (2 * c)) & 3;
                if (bits != 0) ++nodes;
                if (bits == 3) ++inner;
            }
        }
        if (inner > 0 && depth + 1 >= kTreeDepth)
            throw FormatError(path + ": byte " + std::to_string(pos) + ": a node at depth " + std::to_string(depth + 1) +
                              " has children (the tree has 16 levels)");
        pos += 2;
        if (inner > 0) stack.emplace_back(inner, depth);
    };
    read_node(0);
    while (!stack.empty()) {
        auto& top = stack.back();
        if (top.first == 0) {
            stack.pop_back();
            continue;
        }
        --top.first;
        read_node(top.second + 1);
        if (nodes > size) throw FormatError(path + ": more nodes than the header's size " + std::to_string(size));
    }
    if (nodes != size)
        throw FormatError(path + ": the node stream holds " + std::to_string(nodes) + " nodes, the header says " + std::to_string(size));
}

}  // namespace

Map import_bt(const std::string& path, const BtImportOptions& options) {
    const std::string bytes = detail::read_whole_file(path);
    validate_bt(bytes, path);
    octomap::OcTree tree(0.1);
    {
        std::istringstream in(bytes);
        std::ostringstream octomap_log;
        // OctoMap reports failures on std::cerr and by its return value; keep its messages for the error.
        auto* old = std::cerr.rdbuf(octomap_log.rdbuf());
        const bool ok = tree.readBinary(in);
        std::cerr.rdbuf(old);
        if (!ok) throw FormatError(path + ": OctoMap could not read the tree: " + octomap_log.str());
    }
    // A leaf at depth d stands for 8^(16 − d) voxels: count them before expanding any (the leaves are
    // disjoint, so the sum is at most 2^48 and cannot overflow).
    std::uint64_t voxels = 0, leaves = 0;
    for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it) {
        voxels += std::uint64_t(1) << (3 * (kTreeDepth - int(it.getDepth())));
        ++leaves;
    }
    if (options.max_voxels != 0 && voxels > options.max_voxels)
        throw CapacityError(path + ": the tree's " + std::to_string(leaves) + " leaves (" + std::to_string(bytes.size()) +
                            " bytes) expand to " + std::to_string(voxels) + " voxels, more than BtImportOptions::max_voxels = " +
                            std::to_string(options.max_voxels) + "; nothing was imported");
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
    out_options.prior_mean = 0.5;  // OctoMap's unknown space is p = 0.5: the uniform prior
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
        if (!out || !BtWriter::write(tree, out) || !out.flush()) {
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
