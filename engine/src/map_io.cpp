// Saving and loading maps (architecture.md, Map storage): one OpenVDB file that standard tools open,
// restoring every belief bit for bit, written atomically and verified before it is parsed.
//
// File = an ordinary OpenVDB file (float grids `occupancy_mean`, `occupancy_std`, `belief_000` …,
// file metadata with the map's options) followed by a 24-byte trailer: the magic "crmapCK1", the
// little-endian byte length of the VDB part and its Checksum64. OpenVDB readers stop at the end of
// their own data and ignore the trailer; crmap verifies it before handing the file to OpenVDB, so a
// truncated or corrupted file is rejected without being parsed.
#include <dirent.h>
#include <fcntl.h>
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <sstream>

#include "crmap/checksum.h"
#include "crmap/errors.h"
#include "crmap/kernels/crm_math.h"
#include "crmap/map.h"
#include "map_impl.h"

namespace crmap {

namespace {

constexpr char kTrailerMagic[8] = {'c', 'r', 'm', 'a', 'p', 'C', 'K', '1'};
constexpr std::size_t kTrailerSize = 24;
constexpr const char* kFormatName = "crmap-map";
// Version 2 adds the lean tier: metadata compact_tolerance and, for a map with compact records, the
// float grids compact_passes, compact_tilt1, compact_tilt2, compact_odds1, compact_odds2 (a voxel with
// a histogram has compact_passes = −1). Version 3 adds the series bound's compact_odds3 and the records'
// lines, compact_line0 to compact_line3. Version 1 files (no tier) and version 2 files (records without
// them) still load.
constexpr int kFormatVersion = 3;
constexpr int kCompactHead = 6;  // the sums before the lines
constexpr int kCompactFields = kCompactHead + CRM_COMPACT_LINES;
constexpr int kFormerCompactFields = 5;  // version 2: passes, tilt1, tilt2, odds1, odds2
constexpr const char* kCompactGridNames[kCompactFields] = {
    "compact_passes", "compact_tilt1", "compact_tilt2", "compact_odds1", "compact_odds2",
    "compact_odds3",  "compact_line0", "compact_line1", "compact_line2", "compact_line3"};
static_assert(CRM_COMPACT_LINES == 4, "a grid name for every line of a compact record");

// A record's fields in the order of kCompactGridNames.
void compact_fields(const crm_compact& c, float* out) {
    const float head[kCompactHead] = {c.passes, c.tilt1, c.tilt2, c.odds1, c.odds2, c.odds3};
    for (int g = 0; g < kCompactHead; ++g) out[g] = head[g];
    for (int i = 0; i < CRM_COMPACT_LINES; ++i) out[kCompactHead + i] = c.line[i];
}

std::string belief_grid_name(int j) {
    std::string digits = std::to_string(j);
    return "belief_" + std::string(digits.size() < 3 ? 3 - digits.size() : 0, '0') + digits;
}

std::string errno_text() { return std::strerror(errno); }

// Owns a POSIX file descriptor.
class Fd {
public:
    Fd(const std::string& path, int flags) : fd_(::open(path.c_str(), flags | O_CLOEXEC)) {}
    ~Fd() {
        if (fd_ >= 0) ::close(fd_);
    }
    Fd(const Fd&) = delete;
    Fd& operator=(const Fd&) = delete;
    int get() const { return fd_; }
    bool ok() const { return fd_ >= 0; }
    int release() {
        const int f = fd_;
        fd_ = -1;
        return f;
    }

private:
    int fd_;
};

// Reads exactly `size` bytes at `offset`; false on a short read or error.
bool read_at(int fd, void* buf, std::size_t size, off_t offset) {
    auto* p = static_cast<char*>(buf);
    while (size > 0) {
        const ssize_t got = ::pread(fd, p, size, offset);
        if (got <= 0) {
            if (got < 0 && errno == EINTR) continue;
            return false;
        }
        p += got;
        size -= std::size_t(got);
        offset += got;
    }
    return true;
}

bool write_all(int fd, const void* buf, std::size_t size) {
    const auto* p = static_cast<const char*>(buf);
    while (size > 0) {
        const ssize_t put = ::write(fd, p, size);
        if (put < 0) {
            if (errno == EINTR) continue;
            return false;
        }
        p += put;
        size -= std::size_t(put);
    }
    return true;
}

// Checksum of the first `length` bytes of fd; throws with `what` on a read error.
std::uint64_t checksum_prefix(int fd, std::uint64_t length, const std::string& what) {
    Checksum64 sum;
    std::vector<char> buf(std::size_t(1) << 20);
    std::uint64_t done = 0;
    while (done < length) {
        const std::size_t n = std::size_t(std::min<std::uint64_t>(buf.size(), length - done));
        if (!read_at(fd, buf.data(), n, off_t(done))) throw IoError(what + ": read failed at byte " + std::to_string(done));
        sum.update(buf.data(), n);
        done += n;
    }
    return sum.finish();
}

void put_le64(unsigned char* p, std::uint64_t v) {
    for (int i = 0; i < 8; ++i) p[i] = static_cast<unsigned char>(v >> (8 * i));
}

std::uint64_t get_le64(const unsigned char* p) {
    std::uint64_t v = 0;
    for (int i = 7; i >= 0; --i) v = (v << 8) | p[i];
    return v;
}

std::string temporary_path_for(const std::string& path) {
    static std::atomic<unsigned> counter{0};
    return path + ".tmp." + std::to_string(::getpid()) + "." + std::to_string(counter++);
}

// Removes the temporaries that earlier saves to `path` left when their process was killed: files named
// as temporary_path_for names them whose process no longer exists. Those of live processes (a save in
// progress elsewhere) are left alone.
void remove_stale_temporaries(const std::string& path) {
    const auto slash = path.find_last_of('/');
    const std::string dir = slash == std::string::npos ? "." : path.substr(0, slash == 0 ? 1 : slash);
    const std::string prefix = (slash == std::string::npos ? path : path.substr(slash + 1)) + ".tmp.";
    DIR* d = ::opendir(dir.c_str());
    if (!d) return;
    while (const dirent* e = ::readdir(d)) {
        const std::string name = e->d_name;
        if (name.compare(0, prefix.size(), prefix) != 0) continue;
        const std::string rest = name.substr(prefix.size());
        const auto dot = rest.find('.');
        if (dot == std::string::npos || dot == 0 || dot + 1 == rest.size()) continue;
        const std::string pid_text = rest.substr(0, dot), counter = rest.substr(dot + 1);
        auto digits = [](const std::string& t) { return t.size() <= 10 && t.find_first_not_of("0123456789") == std::string::npos; };
        if (!digits(pid_text) || !digits(counter)) continue;
        const long pid = std::stol(pid_text);
        if (pid <= 0 || pid == long(::getpid())) continue;
        if (::kill(pid_t(pid), 0) == 0 || errno != ESRCH) continue;  // alive, or not ours to judge
        ::unlink((dir + "/" + name).c_str());
    }
    ::closedir(d);
}

openvdb::FloatGrid::Ptr topology_grid(const openvdb::Int32Grid& index, float background, const std::string& name) {
    auto tree = std::make_shared<openvdb::FloatTree>(index.tree(), background, openvdb::TopologyCopy());
    auto grid = openvdb::FloatGrid::create(tree);
    grid->setTransform(index.transform().copy());
    grid->setName(name);
    grid->setSaveFloatAsHalf(false);
    return grid;
}

}  // namespace

void Map::save(const std::string& path) const {
    const detail::MapImpl& impl = *impl_;
    impl.sync_host();
    const int n = impl.options.levels;
    // One grid per channel, all with the index grid's topology (architecture.md).
    auto mean_grid = topology_grid(*impl.index, impl.prior_mean, "occupancy_mean");
    auto std_grid = topology_grid(*impl.index, std::sqrt(impl.prior_var), "occupancy_std");
    mean_grid->insertMeta("description", openvdb::StringMetadata("CRM mean occupancy level in [0, 1]"));
    std_grid->insertMeta("description", openvdb::StringMetadata("CRM belief standard deviation (raw, crm.md 5)"));
    std::vector<openvdb::FloatGrid::Ptr> belief_grids;
    for (int j = 0; j < n; ++j)
        belief_grids.push_back(topology_grid(*impl.index, impl.prior[std::size_t(j)], belief_grid_name(j)));
    // The lean tier's records, so that a loaded map goes on exactly as the saved one would.
    std::vector<openvdb::FloatGrid::Ptr> compact_grids;
    if (impl.tiered())
        for (const char* name : kCompactGridNames) compact_grids.push_back(topology_grid(*impl.index, 0.0f, name));
    std::vector<openvdb::FloatTree::LeafNodeType*> compact_leaves(compact_grids.size());

    std::vector<openvdb::FloatTree::LeafNodeType*> leaves(std::size_t(n) + 2);
    std::vector<float> b(static_cast<std::size_t>(n));
    for (auto leaf = impl.index->tree().cbeginLeaf(); leaf; ++leaf) {
        const openvdb::Coord origin = leaf->origin();
        leaves[0] = mean_grid->tree().probeLeaf(origin);
        leaves[1] = std_grid->tree().probeLeaf(origin);
        for (int j = 0; j < n; ++j) leaves[std::size_t(j) + 2] = belief_grids[std::size_t(j)]->tree().probeLeaf(origin);
        for (std::size_t g = 0; g < compact_grids.size(); ++g) compact_leaves[g] = compact_grids[g]->tree().probeLeaf(origin);
        for (auto v = leaf->cbeginValueOn(); v; ++v) {
            const auto offset = v.pos();
            const auto slot = std::size_t(*v);
            leaves[0]->setValueOnly(offset, impl.mean[slot]);
            impl.read_belief(slot, b.data());
            float m, var = impl.caches_variance() ? impl.var[slot] : 0.0f;
            if (!impl.caches_variance()) crm_belief_stats(b.data(), impl.levels.data(), n, &m, &var);
            leaves[1]->setValueOnly(offset, std::sqrt(var));
            for (int j = 0; j < n; ++j) leaves[std::size_t(j) + 2]->setValueOnly(offset, b[std::size_t(j)]);
            if (!compact_grids.empty()) {
                // A voxel with a histogram is written as passes = −1 and zero sums and lines.
                crm_compact c{};
                if (impl.hist[slot] < 0) c = impl.compact[slot];
                else c.passes = -1.0f;
                float fields[kCompactFields];
                compact_fields(c, fields);
                for (std::size_t g = 0; g < compact_leaves.size(); ++g) compact_leaves[g]->setValueOnly(offset, fields[g]);
            }
        }
    }

    openvdb::MetaMap meta;
    meta.insertMeta("crmap_format", openvdb::StringMetadata(kFormatName));
    meta.insertMeta("crmap_format_version", openvdb::Int32Metadata(kFormatVersion));
    meta.insertMeta("levels", openvdb::Int32Metadata(n));
    meta.insertMeta("voxel_size_m", openvdb::DoubleMetadata(impl.options.voxel_size_m));
    meta.insertMeta("prior_mean", openvdb::DoubleMetadata(impl.options.prior_mean));
    meta.insertMeta("prior_strength", openvdb::DoubleMetadata(impl.options.prior_strength));
    meta.insertMeta("state_occupied_probability", openvdb::DoubleMetadata(impl.options.state.occupied_probability));
    meta.insertMeta("state_free_probability", openvdb::DoubleMetadata(impl.options.state.free_probability));
    meta.insertMeta("state_unknown_std_fraction", openvdb::DoubleMetadata(impl.options.state.unknown_std_fraction));
    meta.insertMeta("state_occupied_level", openvdb::DoubleMetadata(impl.options.state.occupied_level));
    meta.insertMeta("max_voxels", openvdb::Int64Metadata(openvdb::Int64(impl.options.max_voxels)));
    meta.insertMeta("storage", openvdb::StringMetadata(to_string(impl.options.storage)));
    meta.insertMeta("compact_tolerance", openvdb::DoubleMetadata(impl.options.compact_tolerance));
    meta.insertMeta("prior_free_path_m", openvdb::DoubleMetadata(impl.options.prior_free_path_m));

    openvdb::GridCPtrVec grids{mean_grid, std_grid};
    for (const auto& g : belief_grids) grids.push_back(g);
    for (const auto& g : compact_grids) grids.push_back(g);

    remove_stale_temporaries(path);
    const std::string tmp = temporary_path_for(path);
    try {
        {
            openvdb::io::File file(tmp);
            file.write(grids, meta);
            file.close();
        }
        Fd fd(tmp, O_RDWR);
        if (!fd.ok()) throw IoError("save " + path + ": cannot reopen " + tmp + ": " + errno_text());
        struct stat st;
        if (::fstat(fd.get(), &st) != 0) throw IoError("save " + path + ": fstat failed: " + errno_text());
        const auto length = std::uint64_t(st.st_size);
        unsigned char trailer[kTrailerSize];
        std::memcpy(trailer, kTrailerMagic, 8);
        put_le64(trailer + 8, length);
        put_le64(trailer + 16, checksum_prefix(fd.get(), length, "save " + path));
        if (::lseek(fd.get(), 0, SEEK_END) < 0 || !write_all(fd.get(), trailer, kTrailerSize))
            throw IoError("save " + path + ": cannot write " + tmp + ": " + errno_text());
        if (::fsync(fd.get()) != 0) throw IoError("save " + path + ": fsync failed: " + errno_text());
        if (::close(fd.release()) != 0) throw IoError("save " + path + ": close failed: " + errno_text());
        if (std::rename(tmp.c_str(), path.c_str()) != 0)
            throw IoError("save " + path + ": cannot rename " + tmp + " over it: " + errno_text());
    } catch (const openvdb::Exception& e) {
        std::remove(tmp.c_str());
        throw IoError("save " + path + ": " + e.what());
    } catch (...) {
        std::remove(tmp.c_str());
        throw;
    }
}

namespace {

// Checks the trailer and the checksum of the whole VDB part before OpenVDB sees the file.
void verify_file(const std::string& path) {
    Fd fd(path, O_RDONLY);
    if (!fd.ok()) throw IoError("load " + path + ": cannot open: " + errno_text());
    struct stat st;
    if (::fstat(fd.get(), &st) != 0) throw IoError("load " + path + ": fstat failed: " + errno_text());
    if (!S_ISREG(st.st_mode)) throw IoError("load " + path + ": not a regular file");
    const auto size = std::uint64_t(st.st_size);
    unsigned char trailer[kTrailerSize];
    if (size < kTrailerSize || !read_at(fd.get(), trailer, kTrailerSize, off_t(size - kTrailerSize)) ||
        std::memcmp(trailer, kTrailerMagic, 8) != 0)
        throw FormatError("load " + path +
                          ": no crmap checksum trailer at the end of the file (it is truncated, or was not written "
                          "by crmap)");
    const std::uint64_t length = get_le64(trailer + 8);
    if (length != size - kTrailerSize)
        throw FormatError("load " + path + ": the trailer records " + std::to_string(length) + " bytes of map data but " +
                          std::to_string(size - kTrailerSize) + " are present");
    if (checksum_prefix(fd.get(), length, "load " + path) != get_le64(trailer + 16))
        throw FormatError("load " + path + ": checksum mismatch: the file is corrupt");
}

template <class MetaT, class T>
T required_meta(const openvdb::MetaMap& meta, const char* key, const std::string& path) {
    auto m = meta.getMetadata<MetaT>(key);
    if (!m) throw FormatError("load " + path + ": missing or mistyped metadata '" + key + "'");
    return m->value();
}

openvdb::FloatGrid::Ptr read_float_grid(openvdb::io::File& file, const std::string& name, const std::string& path) {
    if (!file.hasGrid(name)) throw FormatError("load " + path + ": missing grid '" + name + "'");
    auto grid = openvdb::gridPtrCast<openvdb::FloatGrid>(file.readGrid(name));
    if (!grid) throw FormatError("load " + path + ": grid '" + name + "' is not a float grid");
    return grid;
}

}  // namespace

namespace {

MapOptions read_options(const openvdb::MetaMap& meta, const std::string& path) {
    if (required_meta<openvdb::StringMetadata, std::string>(meta, "crmap_format", path) != kFormatName)
        throw FormatError("load " + path + ": not a crmap map (crmap_format metadata)");
    const int version = required_meta<openvdb::Int32Metadata, int>(meta, "crmap_format_version", path);
    if (version < 1 || version > kFormatVersion)
        throw FormatError("load " + path + ": format version " + std::to_string(version) + " is not supported (this build reads 1 to " +
                          std::to_string(kFormatVersion) + ")");
    MapOptions o;
    o.levels = required_meta<openvdb::Int32Metadata, int>(meta, "levels", path);
    o.voxel_size_m = required_meta<openvdb::DoubleMetadata, double>(meta, "voxel_size_m", path);
    o.prior_mean = required_meta<openvdb::DoubleMetadata, double>(meta, "prior_mean", path);
    o.prior_strength = required_meta<openvdb::DoubleMetadata, double>(meta, "prior_strength", path);
    o.state.occupied_probability = required_meta<openvdb::DoubleMetadata, double>(meta, "state_occupied_probability", path);
    o.state.free_probability = required_meta<openvdb::DoubleMetadata, double>(meta, "state_free_probability", path);
    o.state.unknown_std_fraction = required_meta<openvdb::DoubleMetadata, double>(meta, "state_unknown_std_fraction", path);
    // Files from before the level was a threshold decided at 0.5; they keep deciding as they did.
    const auto level = meta.getMetadata<openvdb::DoubleMetadata>("state_occupied_level");
    o.state.occupied_level = level ? level->value() : 0.5;
    if (const auto budget = meta.getMetadata<openvdb::Int64Metadata>("max_voxels")) {
        if (budget->value() < 0) throw FormatError("load " + path + ": negative max_voxels");
        o.max_voxels = std::size_t(budget->value());
    }
    if (const auto storage = meta.getMetadata<openvdb::StringMetadata>("storage")) {
        try {
            o.storage = storage_from_string(storage->value());
        } catch (const ConfigError& e) {
            throw FormatError("load " + path + ": " + e.what());
        }
    }
    if (const auto tolerance = meta.getMetadata<openvdb::DoubleMetadata>("compact_tolerance"))
        o.compact_tolerance = tolerance->value();
    if (const auto path_m = meta.getMetadata<openvdb::DoubleMetadata>("prior_free_path_m")) o.prior_free_path_m = path_m->value();
    try {
        o.validate();
    } catch (const ConfigError& e) {
        throw FormatError("load " + path + ": invalid options in metadata: " + e.what());
    }
    return o;
}

// A map file's grids are read one at a time: a grid's leaves are dense (512 values each), so holding
// every channel at once cost 62 dense grids, many times the map (4.3 GB for a 557 MiB map of 60 HKU
// keyframes at 0.1 m). Each grid is checked against occupancy_mean's topology and the map's transform.
class GridReader {
public:
    GridReader(openvdb::io::File& file, const MapOptions& o, const std::string& path)
        : file_(file), path_(path), transform_(openvdb::math::Transform::createLinearTransform(o.voxel_size_m)) {}

    /// Reads, checks and returns grid `name`; the first one read (occupancy_mean) sets the topology
    /// every later one must share.
    openvdb::FloatGrid::Ptr read(const std::string& name) {
        auto grid = read_float_grid(file_, name, path_);
        if (grid->transform() != *transform_)
            throw FormatError("load " + path_ + ": grid '" + name + "' does not have the map's linear transform");
        if (grid->tree().activeTileCount() != 0) throw FormatError("load " + path_ + ": grid '" + name + "' has active tiles");
        if (!topology_)
            topology_ = grid;
        else if (!grid->tree().hasSameTopology(topology_->tree()))
            throw FormatError("load " + path_ + ": grid '" + name + "' does not share occupancy_mean's topology");
        return grid;
    }

private:
    openvdb::io::File& file_;
    const std::string& path_;
    openvdb::math::Transform::Ptr transform_;
    openvdb::FloatGrid::Ptr topology_;
};

// Copies channel `channel` of every stored voxel from `grid` into values[slot · stride + channel], the
// slots being the index grid's values (same topology).
void gather_channel(const openvdb::Int32Grid& index, const openvdb::FloatGrid& grid, std::size_t channel, std::size_t stride,
                    std::vector<float>& values) {
    for (auto leaf = index.tree().cbeginLeaf(); leaf; ++leaf) {
        const auto* source = grid.tree().probeConstLeaf(leaf->origin());
        for (auto v = leaf->cbeginValueOn(); v; ++v) values[std::size_t(*v) * stride + channel] = source->getValue(v.pos());
    }
}

// A FormatError "load PATH: " followed by the parts, streamed (voxel coordinates and values as the stream prints them).
template <class... Parts>
[[noreturn]] void voxel_error(const std::string& path, const Parts&... parts) {
    std::ostringstream msg;
    msg << "load " << path << ": ";
    (msg << ... << parts);
    throw FormatError(msg.str());
}

// What the file says of one stored voxel: its masses, its compact record's fields (null when it was saved
// without the tier; fields[0] < 0 for a voxel with a histogram) and its saved statistics.
struct SavedVoxel {
    const float* belief = nullptr;
    const float* fields = nullptr;
    std::size_t field_count = 0;
    float mean = 0.0f, std = 0.0f;
};

// One stored voxel into the map: its belief checked (masses in [0, 1] summing to 1, the saved mean and
// std its own), kept as a compact record when one was saved and materialises to exactly that belief,
// otherwise appended to the pool in the map's storage (the file holds the beliefs as they read back, so
// a compact storage record encodes to the same codes it was saved from). `expanded` holds N floats.
void load_voxel(detail::MapImpl& impl, const SavedVoxel& saved, const openvdb::Coord& voxel, const std::string& path,
                std::vector<float>& expanded) {
    const std::size_t n = expanded.size();
    const float* belief = saved.belief;
    double total = 0.0;
    for (std::size_t j = 0; j < n; ++j) {
        if (!(belief[j] >= 0.0f && belief[j] <= 1.0f))
            voxel_error(path, "belief mass ", j, " of voxel ", voxel, " is ", belief[j]);
        total += belief[j];
    }
    if (!(std::fabs(total - 1.0) < 1e-3)) voxel_error(path, "belief of voxel ", voxel, " sums to ", total);
    bool is_compact = false;
    crm_compact c{};
    if (saved.fields && saved.fields[0] >= 0.0f) {
        float fields[kCompactFields] = {};
        for (std::size_t g = 0; g < saved.field_count; ++g) fields[g] = saved.fields[g];
        for (float x : fields)
            if (!std::isfinite(x)) voxel_error(path, "compact record of voxel ", voxel, " is not finite");
        // A version 2 record has no lines, and its δ³ sum is bounded by τ·Σδ² (every δ it took was ≤ τ).
        const bool former = saved.field_count == kFormerCompactFields;
        const float odds3 = former ? float(impl.options.compact_tolerance) * fields[4] : fields[5];
        c = crm_compact{fields[0], fields[1], fields[2], fields[3], fields[4], odds3, {}};
        // Negative sums of squares or cubes would make the series bound claim less than it holds.
        if (!(c.tilt2 >= 0.0f && c.odds2 >= 0.0f && c.odds3 >= 0.0f))
            voxel_error(path, "compact record of voxel ", voxel, " has a negative sum of squares or cubes");
        for (int i = 0; i < CRM_COMPACT_LINES; ++i) {
            // A line is 0 (empty), w in [CRM_LINE_MIN, 1) or −δ in (−1, 0) (crm_types.h); anything else
            // is no factor a record holds.
            const float w = fields[kCompactHead + i];
            if (!(w == 0.0f || (w >= float(CRM_LINE_MIN) && w < 1.0f) || (w > -1.0f && w < 0.0f)))
                voxel_error(path, "compact record of voxel ", voxel, " has line ", i, " = ", w, ", outside its range");
            c.line[i] = w;
        }
        impl.expand(c, expanded.data());
        if (std::memcmp(expanded.data(), belief, n * sizeof(float)) != 0)
            voxel_error(path, "compact record of voxel ", voxel, " disagrees with its belief");
        is_compact = true;
    }
    std::int32_t hist = -1;
    if (!is_compact) hist = std::int32_t(impl.pool.append_record(impl.pool.encode_stored(belief).data()));
    if (impl.tiered()) {
        impl.compact.push_back(c);
        impl.hist.push_back(hist);
    }
    float m, var;
    crm_belief_stats(belief, impl.levels.data(), int(n), &m, &var);
    if (m != saved.mean || std::sqrt(var) != saved.std)
        voxel_error(path, "occupancy_mean/occupancy_std of voxel ", voxel, " disagree with its belief");
    impl.mean.push_back(m);
    if (impl.caches_variance()) impl.var.push_back(var);
}

}  // namespace

Map Map::load(const std::string& path) {
    verify_file(path);
    try {
        openvdb::initialize();
        openvdb::io::File file(path);
        file.open(false);
        const auto meta = file.getMetadata();
        const MapOptions o = read_options(*meta, path);  // checks the version too
        const int version = required_meta<openvdb::Int32Metadata, int>(*meta, "crmap_format_version", path);
        GridReader grids(file, o, path);
        const auto mean = grids.read("occupancy_mean");
        const auto std_grid = grids.read("occupancy_std");

        auto impl = std::make_unique<detail::MapImpl>(o);
        impl->index = openvdb::Int32Grid::create(std::make_shared<openvdb::Int32Tree>(mean->tree(), -1, openvdb::TopologyCopy()));
        impl->index->setTransform(openvdb::math::Transform::createLinearTransform(o.voxel_size_m));
        impl->index->setName("slot");
        // Slots in leaf order, as the voxels are appended below.
        std::size_t voxels = 0;
        for (auto leaf = impl->index->tree().beginLeaf(); leaf; ++leaf)
            for (auto v = leaf->beginValueOn(); v; ++v) {
                if (voxels == std::size_t(INT32_MAX)) throw FormatError("load " + path + ": more than 2^31 - 1 voxels");
                v.setValue(std::int32_t(voxels++));
            }
        // Every voxel's masses and compact fields, gathered one grid at a time.
        const std::size_t n = std::size_t(o.levels);
        std::vector<float> belief(voxels * n);
        for (std::size_t j = 0; j < n; ++j) gather_channel(*impl->index, *grids.read(belief_grid_name(int(j))), j, n, belief);
        std::size_t field_count = 0;
        if (o.compact_tolerance > 0.0 && file.hasGrid(kCompactGridNames[0]))
            field_count = version >= 3 ? kCompactFields : kFormerCompactFields;  // version 2: the first five sums only
        std::vector<float> fields(voxels * field_count);
        for (std::size_t g = 0; g < field_count; ++g)
            gather_channel(*impl->index, *grids.read(kCompactGridNames[g]), g, field_count, fields);
        file.close();

        std::vector<float> expanded(n);
        impl->reserve_caches(voxels);
        for (auto leaf = impl->index->tree().cbeginLeaf(); leaf; ++leaf) {
            const auto* mean_leaf = mean->tree().probeConstLeaf(leaf->origin());
            const auto* std_leaf = std_grid->tree().probeConstLeaf(leaf->origin());
            for (auto v = leaf->cbeginValueOn(); v; ++v) {
                const auto slot = std::size_t(*v);
                SavedVoxel saved;
                saved.belief = belief.data() + slot * n;
                saved.fields = field_count > 0 ? fields.data() + slot * field_count : nullptr;
                saved.field_count = field_count;
                saved.mean = mean_leaf->getValue(v.pos());
                saved.std = std_leaf->getValue(v.pos());
                load_voxel(*impl, saved, v.getCoord(), path, expanded);
            }
        }
        Map map(o);
        map.impl_ = std::move(impl);
        return map;
    } catch (const Error&) {
        throw;
    } catch (const openvdb::Exception& e) {
        throw FormatError("load " + path + ": " + e.what());
    } catch (const std::bad_alloc&) {
        throw FormatError("load " + path + ": out of memory while reading (corrupt sizes?)");
    } catch (const std::exception& e) {
        throw FormatError("load " + path + ": " + e.what());
    }
}

}  // namespace crmap
