// Saving and loading maps (architecture.md, Map storage): one OpenVDB file that standard tools open,
// restoring every belief bit for bit, written atomically and verified before it is parsed.
//
// File (format version 4) = an ordinary OpenVDB file (float grids `occupancy_mean` and `occupancy_std`,
// file metadata with the map's options), then the belief section, then a 24-byte trailer: the magic
// "crmapCK1", the little-endian byte length of everything before it and its Checksum64. OpenVDB readers
// stop at the end of their own data and ignore what follows; crmap verifies the trailer before handing
// the file to OpenVDB, so a truncated or corrupted file is rejected without being parsed.
//
// The belief section holds every voxel's belief as the map holds it, in the order of occupancy_mean's
// active voxels (leaf order): the histogram record in the map's storage or the lean tier's compact
// record, in chunks compressed with zstd. Versions 1 to 3 held the beliefs as one float grid per level
// (`belief_000` …) and the records as ten `compact_*` grids; an OpenVDB leaf is 512 values however few
// are active, so saving built 62 dense grids (4.35 GB for a 557 MiB map) and wrote them into a file of
// 2.6× the map. They still load.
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
#include <iomanip>
#include <sstream>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <zstd.h>

#include "crmap/checksum.h"
#include "crmap/errors.h"
#include "crmap/kernels/crm_math.h"
#include "crmap/map.h"
#include "map_impl.h"
#include "read_at.h"
#include "vdb_check.h"

namespace crmap {

namespace {

constexpr char kTrailerMagic[8] = {'c', 'r', 'm', 'a', 'p', 'C', 'K', '1'};
constexpr std::size_t kTrailerSize = 24;
constexpr const char* kFormatName = "crmap-map";
// Version 2 adds the lean tier: metadata compact_tolerance and, for a map with compact records, the
// float grids compact_passes, compact_tilt1, compact_tilt2, compact_odds1, compact_odds2 (a voxel with
// a histogram has compact_passes = −1). Version 3 adds the series bound's compact_odds3 and the records'
// lines, compact_line0 to compact_line3. Version 4 moves the beliefs and the records out of the grids
// into the belief section (BeliefSectionWriter). Files of every earlier version still load.
constexpr int kFormatVersion = 4;
constexpr int kFirstSectionVersion = 4;
constexpr int kCompactHead = 6;  // the sums before the lines
constexpr int kCompactFields = kCompactHead + CRM_COMPACT_LINES;
constexpr int kFormerCompactFields = 5;  // version 2: passes, tilt1, tilt2, odds1, odds2
constexpr const char* kCompactGridNames[kCompactFields] = {
    "compact_passes", "compact_tilt1", "compact_tilt2", "compact_odds1", "compact_odds2",
    "compact_odds3",  "compact_line0", "compact_line1", "compact_line2", "compact_line3"};
static_assert(CRM_COMPACT_LINES == 4, "a grid name for every line of a compact record");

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

using detail::read_at;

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

// Adds the first `length` bytes of fd to `sum`; throws with `what` on a read error.
void checksum_prefix(int fd, std::uint64_t length, Checksum64& sum, const std::string& what) {
    std::vector<char> buf(std::size_t(1) << 20);
    std::uint64_t done = 0;
    while (done < length) {
        const std::size_t n = std::size_t(std::min<std::uint64_t>(buf.size(), length - done));
        if (!read_at(fd, buf.data(), n, off_t(done))) throw IoError(what + ": read failed at byte " + std::to_string(done));
        sum.update(buf.data(), n);
        done += n;
    }
}

std::uint64_t checksum_prefix(int fd, std::uint64_t length, const std::string& what) {
    Checksum64 sum;
    checksum_prefix(fd, length, sum, what);
    return sum.finish();
}

// Little-endian integers of `Bytes` bytes.
template <int Bytes>
void put_le(unsigned char* p, std::uint64_t v) {
    for (int i = 0; i < Bytes; ++i) p[i] = static_cast<unsigned char>(v >> (8 * i));
}

template <int Bytes>
std::uint64_t get_le(const unsigned char* p) {
    std::uint64_t v = 0;
    for (int i = Bytes - 1; i >= 0; --i) v = (v << 8) | p[i];
    return v;
}

void put_le64(unsigned char* p, std::uint64_t v) { put_le<8>(p, v); }
void put_le32(unsigned char* p, std::uint32_t v) { put_le<4>(p, v); }
std::uint64_t get_le64(const unsigned char* p) { return get_le<8>(p); }
std::uint32_t get_le32(const unsigned char* p) { return std::uint32_t(get_le<4>(p)); }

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

// The belief section of a version 4 file:
//   header  "crmapBS4", u64 voxels, u32 levels, u32 histogram record bytes, u32 compact record bytes
//           (sizeof(crm_compact) for a map with the lean tier, else 0), u32 most voxels per chunk;
//   chunks  u32 voxels, u32 of them with a histogram, u32 compressed bytes, then one zstd frame of:
//           a tag per voxel (kTagHistogram, kTagCompact) padded with zeros to a multiple of 8 bytes (so
//           that the records after it are aligned for the pool's float32 and float16 reads), the
//           histogram records as the pool stores them (BeliefPool: float32, float16 codes or log8), then
//           the compact records (crm_compact);
//   footer  u64 offset of the header (the OpenVDB part's length), "crmapBE4".
// Voxels come in the order of the index grid's active voxels, leaf by leaf, which is occupancy_mean's.
// Integers are little-endian; records are the host's bytes, so files move between little-endian hosts
// (x86-64, arm64: every host crmap builds for).
static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__, "map files hold records in little-endian byte order");
constexpr char kSectionMagic[8] = {'c', 'r', 'm', 'a', 'p', 'B', 'S', '4'};
constexpr char kSectionEndMagic[8] = {'c', 'r', 'm', 'a', 'p', 'B', 'E', '4'};
constexpr std::size_t kSectionHeaderBytes = 8 + 8 + 4 * 4;
constexpr std::size_t kSectionFooterBytes = 8 + 8;
constexpr std::size_t kChunkHeaderBytes = 3 * 4;
constexpr unsigned char kTagHistogram = 0, kTagCompact = 1;
// zstd's fastest level: levels 3 and 6 made a 60-keyframe HKU map's records 0.5 % and 2 % smaller in 1.8×
// and 4.1× the time (docs/storage.md).
constexpr int kCompressionLevel = 1;

// The bytes a chunk's tags take, padded.
constexpr std::uint64_t tag_bytes(std::uint64_t voxels) { return (voxels + 7) / 8 * 8; }

// The most voxels a chunk holds: 2^16, fewer where records are large, so that a chunk's records stay
// within 16 MiB (13 MB for 50 float32 levels); this bounds what saving and loading hold beyond the map.
std::uint32_t chunk_voxels_for(std::size_t record_bytes) {
    const std::size_t largest = std::max(record_bytes, sizeof(crm_compact)) + 1;
    return std::uint32_t(std::max<std::size_t>(1, std::min<std::size_t>(std::size_t(1) << 16, (std::size_t(16) << 20) / largest)));
}

struct ZstdFree {
    void operator()(ZSTD_CCtx* c) const { ZSTD_freeCCtx(c); }
    void operator()(ZSTD_DCtx* d) const { ZSTD_freeDCtx(d); }
};

// Streams beliefs into a belief section at the end of an open file, one chunk in memory at a time, and
// adds every byte it writes to `sum`.
class BeliefSectionWriter {
public:
    BeliefSectionWriter(int fd, Checksum64& sum, std::uint64_t voxels, int levels, std::size_t record_bytes, bool tiered,
                        const std::string& what)
        : fd_(fd), sum_(sum), record_bytes_(record_bytes), chunk_voxels_(chunk_voxels_for(record_bytes)), what_(what),
          context_(ZSTD_createCCtx()) {
        if (!context_) throw IoError(what + ": cannot create a zstd compression context");
        unsigned char header[kSectionHeaderBytes];
        std::memcpy(header, kSectionMagic, 8);
        put_le64(header + 8, voxels);
        put_le32(header + 16, std::uint32_t(levels));
        put_le32(header + 20, std::uint32_t(record_bytes));
        put_le32(header + 24, tiered ? std::uint32_t(sizeof(crm_compact)) : 0u);
        put_le32(header + 28, chunk_voxels_);
        put(header, sizeof header);
    }

    void histogram(const unsigned char* record) {
        tags_.push_back(kTagHistogram);
        histograms_.insert(histograms_.end(), record, record + record_bytes_);
        if (tags_.size() == chunk_voxels_) flush();
    }

    void compact(const crm_compact& c) {
        tags_.push_back(kTagCompact);
        const auto* bytes = reinterpret_cast<const unsigned char*>(&c);
        compacts_.insert(compacts_.end(), bytes, bytes + sizeof c);
        if (tags_.size() == chunk_voxels_) flush();
    }

    /// Writes the last chunk and the footer that points back to the header at `header_offset`.
    void finish(std::uint64_t header_offset) {
        flush();
        unsigned char footer[kSectionFooterBytes];
        put_le64(footer, header_offset);
        std::memcpy(footer + 8, kSectionEndMagic, 8);
        put(footer, sizeof footer);
    }

private:
    void flush() {
        if (tags_.empty()) return;
        raw_.assign(tags_.begin(), tags_.end());
        raw_.resize(std::size_t(tag_bytes(tags_.size())), 0);
        raw_.insert(raw_.end(), histograms_.begin(), histograms_.end());
        raw_.insert(raw_.end(), compacts_.begin(), compacts_.end());
        out_.resize(kChunkHeaderBytes + ZSTD_compressBound(raw_.size()));
        const std::size_t packed_bytes = ZSTD_compressCCtx(context_.get(), out_.data() + kChunkHeaderBytes, out_.size() - kChunkHeaderBytes,
                                                           raw_.data(), raw_.size(), kCompressionLevel);
        if (ZSTD_isError(packed_bytes)) throw IoError(what_ + ": compressing beliefs failed: " + ZSTD_getErrorName(packed_bytes));
        put_le32(out_.data(), std::uint32_t(tags_.size()));
        put_le32(out_.data() + 4, std::uint32_t(histograms_.size() / record_bytes_));
        put_le32(out_.data() + 8, std::uint32_t(packed_bytes));
        put(out_.data(), kChunkHeaderBytes + packed_bytes);
        tags_.clear();
        histograms_.clear();
        compacts_.clear();
    }

    void put(const unsigned char* bytes, std::size_t size) {
        if (!write_all(fd_, bytes, size)) throw IoError(what_ + ": write failed: " + errno_text());
        sum_.update(bytes, size);
    }

    int fd_;
    Checksum64& sum_;
    std::size_t record_bytes_;
    std::uint32_t chunk_voxels_;
    const std::string& what_;
    std::unique_ptr<ZSTD_CCtx, ZstdFree> context_;
    std::vector<unsigned char> tags_, histograms_, compacts_, raw_, out_;
};

}  // namespace

void Map::save(const std::string& path) const {
    const detail::MapImpl& impl = this->impl();
    impl.sync_host();
    remove_stale_temporaries(path);
    const std::string tmp = temporary_path_for(path), what = "save " + path;
    // The temporary is made first: a folder that is missing or cannot be written fails here, with the
    // reason, before the grids are built. It is removed unless the rename below takes it over.
    {
        const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
        if (fd < 0) throw IoError(what + ": cannot create " + tmp + ": " + errno_text());
        ::close(fd);
    }
    struct RemovedUnlessRenamed {
        const std::string& path;
        bool renamed = false;
        ~RemovedUnlessRenamed() {
            if (!renamed) std::remove(path.c_str());
        }
    } temporary{tmp};
    const int n = impl.options.levels;
    // The statistics, as grids with the index grid's topology that any OpenVDB tool opens.
    auto mean_grid = topology_grid(*impl.index, impl.prior_mean, "occupancy_mean");
    auto std_grid = topology_grid(*impl.index, std::sqrt(impl.prior_var), "occupancy_std");
    mean_grid->insertMeta("description", openvdb::StringMetadata("CRM mean occupancy level in [0, 1]"));
    std_grid->insertMeta("description", openvdb::StringMetadata("CRM belief standard deviation (raw, crm.md 5)"));
    // Leaf by leaf in parallel (each leaf's values are its own): most of a save's time is here, in the
    // materialisation of compact voxels for their std, which are taken CRM_COMPACT_BATCH at a time as the
    // belief pass takes their means (crm_compact_stats16: the variance crm_belief_stats gives each).
    std::vector<const openvdb::Int32Tree::LeafNodeType*> leaves;
    leaves.reserve(impl.index->tree().leafCount());
    for (auto leaf = impl.index->tree().cbeginLeaf(); leaf; ++leaf) leaves.push_back(leaf.getLeaf());
    tbb::parallel_for(tbb::blocked_range<std::size_t>(0, leaves.size(), 64), [&](const tbb::blocked_range<std::size_t>& range) {
        std::vector<float> b(static_cast<std::size_t>(n));
        using StdAt = std::pair<openvdb::FloatTree::LeafNodeType*, openvdb::Index>;  // where a voxel's std goes
        detail::CompactBatch<StdAt> waiting;
        auto settle = [&](const crm_compact* records, const StdAt* std_of, int count) {
            float means[CRM_COMPACT_BATCH], vars[CRM_COMPACT_BATCH];
            impl.compact_stats(records, count, means, vars, nullptr, nullptr);
            for (int r = 0; r < count; ++r) std_of[r].first->setValueOnly(std_of[r].second, std::sqrt(vars[r]));
        };
        for (std::size_t i = range.begin(); i != range.end(); ++i) {
            const auto& leaf = *leaves[i];
            auto* mean_leaf = mean_grid->tree().probeLeaf(leaf.origin());
            auto* std_leaf = std_grid->tree().probeLeaf(leaf.origin());
            for (auto v = leaf.cbeginValueOn(); v; ++v) {
                const auto slot = std::size_t(*v);
                mean_leaf->setValueOnly(v.pos(), impl.mean[slot]);
                if (impl.caches_variance()) {
                    std_leaf->setValueOnly(v.pos(), std::sqrt(impl.var[slot]));
                } else if (impl.hist_slot(slot) < 0) {
                    waiting.push(impl.compact[slot], StdAt{std_leaf, v.pos()}, settle);
                } else {
                    float m, var;
                    impl.read_belief(slot, b.data());
                    crm_belief_stats(b.data(), impl.levels.data(), n, &m, &var);
                    std_leaf->setValueOnly(v.pos(), std::sqrt(var));
                }
            }
        }
        waiting.flush(settle);
    });

    openvdb::MetaMap meta;
    meta.insertMeta("crmap_format", openvdb::StringMetadata(kFormatName));
    meta.insertMeta("crmap_format_version", openvdb::Int32Metadata(kFormatVersion));
    meta.insertMeta("crmap_beliefs", openvdb::StringMetadata("in crmap's belief section after the OpenVDB data"));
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

    try {
        {
            openvdb::io::File file(tmp);
            file.write(openvdb::GridCPtrVec{mean_grid, std_grid}, meta);
            file.close();
        }
        mean_grid.reset();
        std_grid.reset();
        Fd fd(tmp, O_RDWR);
        if (!fd.ok()) throw IoError(what + ": cannot reopen " + tmp + ": " + errno_text());
        struct stat st;
        if (::fstat(fd.get(), &st) != 0) throw IoError(what + ": fstat failed: " + errno_text());
        const auto vdb_length = std::uint64_t(st.st_size);
        Checksum64 sum;
        checksum_prefix(fd.get(), vdb_length, sum, what);
        if (::lseek(fd.get(), 0, SEEK_END) < 0) throw IoError(what + ": cannot seek in " + tmp + ": " + errno_text());
        BeliefSectionWriter section(fd.get(), sum, impl.size(), n, impl.pool.record_bytes(), impl.tiered(), what);
        for (auto leaf = impl.index->tree().cbeginLeaf(); leaf; ++leaf)
            for (auto v = leaf->cbeginValueOn(); v; ++v) {
                const auto slot = std::size_t(*v);
                const std::int32_t h = impl.hist_slot(slot);
                if (h >= 0)
                    section.histogram(impl.pool.bytes(std::size_t(h)));
                else
                    section.compact(impl.compact[slot]);
            }
        section.finish(vdb_length);
        if (::fstat(fd.get(), &st) != 0) throw IoError(what + ": fstat failed: " + errno_text());
        unsigned char trailer[kTrailerSize];
        std::memcpy(trailer, kTrailerMagic, 8);
        put_le64(trailer + 8, std::uint64_t(st.st_size));
        put_le64(trailer + 16, sum.finish());
        if (!write_all(fd.get(), trailer, kTrailerSize)) throw IoError(what + ": cannot write " + tmp + ": " + errno_text());
        if (::fsync(fd.get()) != 0) throw IoError(what + ": fsync failed: " + errno_text());
        if (::close(fd.release()) != 0) throw IoError(what + ": close failed: " + errno_text());
        if (std::rename(tmp.c_str(), path.c_str()) != 0)
            throw IoError(what + ": cannot rename " + tmp + " over it: " + errno_text());
        temporary.renamed = true;
    } catch (const openvdb::Exception& e) {
        throw IoError(what + ": " + e.what());
    }
}

namespace {

// Checks the trailer and the checksum of everything before it before OpenVDB sees the file open as `fd`;
// returns the length of what the checksum covers.
std::uint64_t verify_file(const Fd& fd, const std::string& path) {
    if (!fd.ok()) throw IoError("load " + path + ": cannot open: " + errno_text());
    struct stat st;
    if (::fstat(fd.get(), &st) != 0) throw IoError("load " + path + ": fstat failed: " + errno_text());
    if (!S_ISREG(st.st_mode)) throw IoError("load " + path + ": not a regular file");
    const auto size = std::uint64_t(st.st_size);
    unsigned char trailer[kTrailerSize];
    if (size < kTrailerSize || !read_at(fd.get(), trailer, kTrailerSize, off_t(size - kTrailerSize)) ||
        std::memcmp(trailer, kTrailerMagic, 8) != 0)
        throw FormatError("load " + path +
                          ": no crmap checksum trailer at the end of the file (it is truncated, has bytes appended, or "
                          "was not written by crmap)");
    const std::uint64_t length = get_le64(trailer + 8);
    if (length != size - kTrailerSize)
        throw FormatError("load " + path + ": the trailer records " + std::to_string(length) + " bytes of map data but " +
                          std::to_string(size - kTrailerSize) + " are present");
    if (checksum_prefix(fd.get(), length, "load " + path) != get_le64(trailer + 16))
        throw FormatError("load " + path + ": checksum mismatch: the file is corrupt");
    return length;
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

// A version 1 to 3 file's grids are read one at a time: a grid's leaves are dense (512 values each), so holding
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

// A FormatError "load PATH: " followed by the parts, streamed (voxel coordinates and values as the stream
// prints them).
template <class... Parts>
[[noreturn]] void load_error(const std::string& path, const Parts&... parts) {
    std::ostringstream msg;
    msg << "load " << path << ": ";
    (msg << ... << parts);
    throw FormatError(msg.str());
}

// Reads the belief section of a version 4 file (BeliefSectionWriter), one chunk in memory at a time,
// and hands out its voxels in order. Every count is checked against the map it must describe, and a
// chunk's compressed size against what its counts allow, before anything is allocated: a hostile file
// costs at most one chunk.
class BeliefSectionReader {
public:
    /// The section of the checksummed `length` bytes of the file open as `fd` (named `path` in errors),
    /// for `voxels` voxels of a map with options `o` (the OpenVDB part's count and the metadata's options).
    BeliefSectionReader(int fd, const std::string& path, std::uint64_t length, std::uint64_t voxels, const MapOptions& o)
        : fd_(fd), path_(path), voxels_(voxels), context_(ZSTD_createDCtx()) {
        if (!context_) throw IoError("load " + path + ": cannot create a zstd decompression context");
        unsigned char footer[kSectionFooterBytes];
        if (length < kSectionFooterBytes || !read_at(fd_, footer, sizeof footer, off_t(length - kSectionFooterBytes)) ||
            std::memcmp(footer + 8, kSectionEndMagic, 8) != 0)
            load_error(path_, "no belief section footer before the trailer");
        end_offset_ = length - kSectionFooterBytes;
        offset_ = get_le64(footer);
        unsigned char header[kSectionHeaderBytes];
        if (offset_ > end_offset_ || end_offset_ - offset_ < kSectionHeaderBytes ||
            !read_at(fd_, header, sizeof header, off_t(offset_)) || std::memcmp(header, kSectionMagic, 8) != 0)
            load_error(path_, "the belief section footer does not point at a belief section");
        offset_ += kSectionHeaderBytes;
        record_bytes_ = std::uint32_t(detail::record_bytes(o.levels, o.storage));
        compact_bytes_ = o.compact_tolerance > 0.0 ? std::uint32_t(sizeof(crm_compact)) : 0u;
        if (get_le64(header + 8) != voxels)
            load_error(path_, "the belief section holds ", get_le64(header + 8), " voxels, occupancy_mean ", voxels);
        if (get_le32(header + 16) != std::uint32_t(o.levels) || get_le32(header + 20) != record_bytes_ ||
            get_le32(header + 24) != compact_bytes_)
            load_error(path_, "the belief section's records (", get_le32(header + 16), " levels, ", get_le32(header + 20), " and ",
                        get_le32(header + 24), " bytes) are not those of the map's options");
        chunk_voxels_ = get_le32(header + 28);
        if (chunk_voxels_ == 0 || chunk_voxels_ > chunk_voxels_for(record_bytes_))
            load_error(path_, "belief section chunks of ", chunk_voxels_, " voxels");
    }

    /// The next voxel's record: true and `record` at the pool record of a voxel with a histogram
    /// (aligned as the pool's records are), false and `record` at the crm_compact of a voxel kept as a
    /// compact record (unaligned: copy it out).
    bool next(const unsigned char*& record) {
        if (next_tag_ == chunk_end_) read_chunk();
        if (raw_[next_tag_++] == kTagHistogram) {
            record = raw_.data() + next_histogram_;
            next_histogram_ += record_bytes_;
            return true;
        }
        record = raw_.data() + next_compact_;
        next_compact_ += compact_bytes_;
        return false;
    }

    /// Checks that every voxel was read and that the section ends at its footer.
    void finish() {
        if (read_ != voxels_ || next_tag_ != chunk_end_ || offset_ != end_offset_)
            load_error(path_, "the belief section does not end after its voxels");
    }

private:
    void read_chunk() {
        unsigned char header[kChunkHeaderBytes];
        if (end_offset_ - offset_ < kChunkHeaderBytes || !read_at(fd_, header, sizeof header, off_t(offset_)))
            load_error(path_, "the belief section ends after ", read_, " of its ", voxels_, " voxels");
        offset_ += kChunkHeaderBytes;
        const std::uint64_t count = get_le32(header), histograms = get_le32(header + 4), packed_bytes = get_le32(header + 8);
        if (count == 0 || count > chunk_voxels_ || count > voxels_ - read_ || histograms > count ||
            (compact_bytes_ == 0 && histograms != count))
            load_error(path_, "belief section chunk at voxel ", read_, " claims ", count, " voxels, ", histograms, " with a histogram");
        const std::uint64_t raw_bytes = tag_bytes(count) + histograms * record_bytes_ + (count - histograms) * compact_bytes_;
        if (packed_bytes > end_offset_ - offset_ || packed_bytes > ZSTD_compressBound(std::size_t(raw_bytes)))
            load_error(path_, "belief section chunk at voxel ", read_, " claims ", packed_bytes, " compressed bytes");
        packed_.resize(std::size_t(packed_bytes));
        if (!read_at(fd_, packed_.data(), packed_.size(), off_t(offset_))) throw IoError("load " + path_ + ": read failed");
        offset_ += packed_bytes;
        if (ZSTD_findFrameCompressedSize(packed_.data(), packed_.size()) != packed_bytes ||
            ZSTD_getFrameContentSize(packed_.data(), packed_.size()) != raw_bytes)
            load_error(path_, "belief section chunk at voxel ", read_, " does not hold the records it claims");
        raw_.resize(std::size_t(raw_bytes));
        const std::size_t got = ZSTD_decompressDCtx(context_.get(), raw_.data(), raw_.size(), packed_.data(), packed_.size());
        if (ZSTD_isError(got) || got != raw_bytes) load_error(path_, "belief section chunk at voxel ", read_, " does not decompress");
        std::uint64_t tagged = 0;
        for (std::size_t i = 0; i < count; ++i) {
            if (raw_[i] != kTagHistogram && raw_[i] != kTagCompact) load_error(path_, "voxel ", read_ + i, " has record tag ", int(raw_[i]));
            tagged += raw_[i] == kTagHistogram;
        }
        if (tagged != histograms)
            load_error(path_, "belief section chunk at voxel ", read_, " tags ", tagged, " histograms, not ", histograms);
        next_tag_ = 0;
        chunk_end_ = std::size_t(count);
        next_histogram_ = std::size_t(tag_bytes(count));
        next_compact_ = next_histogram_ + std::size_t(histograms) * record_bytes_;
        read_ += count;
    }

    int fd_;
    const std::string& path_;
    std::uint64_t voxels_, read_ = 0, offset_ = 0, end_offset_ = 0;
    std::uint32_t record_bytes_ = 0, compact_bytes_ = 0, chunk_voxels_ = 0;
    std::unique_ptr<ZSTD_DCtx, ZstdFree> context_;
    std::vector<unsigned char> packed_, raw_;
    std::size_t next_tag_ = 0, chunk_end_ = 0, next_histogram_ = 0, next_compact_ = 0;
};

// A compact record as the file gives it, checked: finite, no negative count of passes or sum of their δ,
// no negative sum of squares or cubes (the series bound would claim less than it holds), every line in
// its range.
crm_compact checked_compact(const crm_compact& c, const openvdb::Coord& voxel, const std::string& path) {
    float fields[sizeof(crm_compact) / sizeof(float)];
    std::memcpy(fields, &c, sizeof fields);
    for (float x : fields)
        if (!std::isfinite(x)) load_error(path, "compact record of voxel ", voxel, " is not finite");
    if (!(c.passes >= 0.0f && c.odds1 >= 0.0f))
        load_error(path, "compact record of voxel ", voxel, " has a negative count of passes or sum of their δ");
    if (!(c.tilt2 >= 0.0f && c.odds2 >= 0.0f && c.odds3 >= 0.0f))
        load_error(path, "compact record of voxel ", voxel, " has a negative sum of squares or cubes");
    for (int i = 0; i < CRM_COMPACT_LINES; ++i) {
        // A line is 0 (empty), w in [CRM_LINE_MIN, 1) or −δ in (−1, 0) (crm_types.h); anything else is
        // no factor a record holds.
        const float w = c.line[i];
        if (!(w == 0.0f || (w >= float(CRM_LINE_MIN) && w < 1.0f) || (w > -1.0f && w < 0.0f)))
            load_error(path, "compact record of voxel ", voxel, " has line ", i, " = ", w, ", outside its range");
    }
    return c;
}

// The compact record of a version 2 or 3 file, from its fields in the order of kCompactGridNames (a
// version 2 record has no lines, and its δ³ sum is bounded by τ·Σδ²: every δ it took was ≤ τ).
crm_compact former_compact(const float* fields, std::size_t field_count, double tolerance, const openvdb::Coord& voxel,
                           const std::string& path) {
    float f[kCompactFields] = {};
    for (std::size_t g = 0; g < field_count; ++g) f[g] = fields[g];
    const bool former = field_count == kFormerCompactFields;
    crm_compact c{f[0], f[1], f[2], f[3], f[4], former ? float(tolerance) * f[4] : f[5], {}};
    for (int i = 0; i < CRM_COMPACT_LINES; ++i) c.line[i] = f[kCompactHead + i];
    return checked_compact(c, voxel, path);
}

// A belief is normalised in float: its sum is 1 up to rounding, and a mass that holds nearly all of it
// may come out a rounding above 1 (1 + 2^-23 is common at 2 levels). Loading checks both against this
// allowance, far above any rounding and far below any belief that is not one.
constexpr double kNormalisationSlack = 1e-3;

// One stored voxel into the map: its belief checked (masses in [0, 1] summing to 1, the saved mean and
// std its own) and kept as the compact record `compact` when there is one, else as the pool record
// `record` or, where the file holds no record (versions 1 to 3), the record the belief was decoded from
// (BeliefPool::encode_stored: a compact storage record encodes to the same codes it was saved from).
void store_voxel(detail::MapImpl& impl, const float* belief, const crm_compact* compact, const unsigned char* record,
                 float saved_mean, float saved_std, const openvdb::Coord& voxel, const std::string& path) {
    const int n = impl.options.levels;
    double total = 0.0;
    for (int j = 0; j < n; ++j) {
        if (!(belief[j] >= 0.0f && double(belief[j]) < 1.0 + kNormalisationSlack))
            load_error(path, "belief mass ", j, " of voxel ", voxel, " is ", std::setprecision(9), belief[j]);
        total += belief[j];
    }
    if (!(std::fabs(total - 1.0) < kNormalisationSlack))
        load_error(path, "belief of voxel ", voxel, " sums to ", std::setprecision(9), total);
    float m, var;
    crm_belief_stats(belief, impl.levels.data(), n, &m, &var);
    if (m != saved_mean || std::sqrt(var) != saved_std)
        load_error(path, "occupancy_mean/occupancy_std of voxel ", voxel, " disagree with its belief");
    std::int32_t hist = -1;
    if (!compact) hist = std::int32_t(record ? impl.pool.append_record(record) : impl.pool.append_record(impl.pool.encode_stored(belief).data()));
    if (impl.tiered()) {
        impl.compact.push_back(compact ? *compact : crm_compact{});
        impl.hist.push_back(hist);
    }
    impl.mean.push_back(m);
    if (impl.caches_variance()) impl.var.push_back(var);
}

// Calls fn(slot, voxel, saved mean, saved std) for every stored voxel in the index grid's leaf order, the
// order of the slots and of the belief section.
template <class Fn>
void for_each_saved_voxel(const openvdb::Int32Grid& index, const openvdb::FloatGrid& mean,
                          const openvdb::FloatGrid& std_grid, Fn&& fn) {
    for (auto leaf = index.tree().cbeginLeaf(); leaf; ++leaf) {
        const auto* mean_leaf = mean.tree().probeConstLeaf(leaf->origin());
        const auto* std_leaf = std_grid.tree().probeConstLeaf(leaf->origin());
        for (auto v = leaf->cbeginValueOn(); v; ++v)
            fn(std::size_t(*v), v.getCoord(), mean_leaf->getValue(v.pos()), std_leaf->getValue(v.pos()));
    }
}

}  // namespace

Map Map::load(const std::string& path) {
    // Every read goes through the descriptor whose contents the checksum verified: OpenVDB opens it as
    // /proc/self/fd/N, so a save that renames a new file over `path` meanwhile (another process writing
    // the map as this one reads it) changes nothing of what is read. Without /proc, OpenVDB opens `path`.
    const Fd fd(path, O_RDONLY);
    const std::uint64_t length = verify_file(fd, path);
    // A checksum proves only that the file is whole; a file crafted to carry a valid one would meet
    // OpenVDB's reader, which allocates what the stream declares, with nothing in between.
    detail::check_vdb_structure(fd.get(), length, path);
    const std::string same_file = "/proc/self/fd/" + std::to_string(fd.get());
    const std::string& vdb_path = ::access(same_file.c_str(), R_OK) == 0 ? same_file : path;
    try {
        openvdb::initialize();
        openvdb::io::File file(vdb_path);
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
        const std::size_t n = std::size_t(o.levels);
        std::vector<float> belief(n);
        impl->reserve_caches(voxels);
        if (version >= kFirstSectionVersion) {
            // The beliefs as the map held them, from the belief section.
            file.close();
            BeliefSectionReader section(fd.get(), path, length, voxels, o);
            // Compact voxels wait here, up to CRM_COMPACT_BATCH, for the statistics of their beliefs, taken
            // together as saving took their std (crm_compact_stats16: the mean and variance crm_belief_stats gives
            // each record's belief): its masses must sum to 1, as store_voxel checks a histogram's (a record
            // whose sums are large enough to overflow its log-masses fails here), and the mean and std saved
            // beside it must be its own.
            struct Saved {
                std::size_t slot;
                openvdb::Coord voxel;
                float mean, std;
            };
            detail::CompactBatch<Saved> waiting;
            auto settle = [&](const crm_compact* records, const Saved* saved, int count) {
                float means[CRM_COMPACT_BATCH], vars[CRM_COMPACT_BATCH], totals[CRM_COMPACT_BATCH];
                impl->compact_stats(records, count, means, vars, nullptr, totals);
                for (int r = 0; r < count; ++r) {
                    if (!(std::fabs(double(totals[r]) - 1.0) < kNormalisationSlack))
                        load_error(path, "belief of voxel ", saved[r].voxel, " sums to ", std::setprecision(9), totals[r]);
                    if (means[r] != saved[r].mean || std::sqrt(vars[r]) != saved[r].std)
                        load_error(path, "occupancy_mean/occupancy_std of voxel ", saved[r].voxel, " disagree with its belief");
                    impl->mean[saved[r].slot] = means[r];
                }
            };
            for_each_saved_voxel(*impl->index, *mean, *std_grid, [&](std::size_t, const openvdb::Coord& voxel, float saved_mean,
                                                                     float saved_std) {
                const unsigned char* record = nullptr;
                if (section.next(record)) {
                    if (o.storage == BeliefStorage::Log8 && record[0] >= CRM_LOG8_SCALES)
                        load_error(path, "log8 record of voxel ", voxel, " has scale ", int(record[0]));
                    impl->pool.decode(record, belief.data());
                    store_voxel(*impl, belief.data(), nullptr, record, saved_mean, saved_std, voxel, path);
                    return;
                }
                crm_compact c;
                std::memcpy(&c, record, sizeof c);
                c = checked_compact(c, voxel, path);
                const std::size_t slot = impl->size();
                impl->compact.push_back(c);  // a compact record exists only in a tiered map
                impl->hist.push_back(-1);
                impl->mean.push_back(0.0f);  // its mean when it settles
                waiting.push(c, Saved{slot, voxel, saved_mean, saved_std}, settle);
            });
            waiting.flush(settle);
            section.finish();
        } else {
            // Versions 1 to 3: every voxel's masses and compact fields, gathered one grid at a time.
            std::vector<float> beliefs(voxels * n);
            for (std::size_t j = 0; j < n; ++j) gather_channel(*impl->index, *grids.read(belief_grid_name(int(j))), j, n, beliefs);
            std::size_t field_count = 0;
            if (o.compact_tolerance > 0.0 && file.hasGrid(kCompactGridNames[0]))
                field_count = version >= 3 ? kCompactFields : kFormerCompactFields;  // version 2: the first five sums only
            std::vector<float> fields(voxels * field_count);
            for (std::size_t g = 0; g < field_count; ++g)
                gather_channel(*impl->index, *grids.read(kCompactGridNames[g]), g, field_count, fields);
            file.close();
            for_each_saved_voxel(*impl->index, *mean, *std_grid, [&](std::size_t slot, const openvdb::Coord& voxel,
                                                                     float saved_mean, float saved_std) {
                const float* saved = beliefs.data() + slot * n;
                // A voxel with a histogram was saved with passes = −1.
                const float* record_fields = field_count > 0 ? fields.data() + slot * field_count : nullptr;
                if (!record_fields || record_fields[0] < 0.0f) {
                    store_voxel(*impl, saved, nullptr, nullptr, saved_mean, saved_std, voxel, path);
                    return;
                }
                const crm_compact c = former_compact(record_fields, field_count, o.compact_tolerance, voxel, path);
                impl->expand(c, belief.data());
                if (std::memcmp(belief.data(), saved, n * sizeof(float)) != 0)
                    load_error(path, "compact record of voxel ", voxel, " disagrees with its belief");
                store_voxel(*impl, saved, &c, nullptr, saved_mean, saved_std, voxel, path);
            });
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
