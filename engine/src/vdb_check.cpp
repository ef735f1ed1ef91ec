// The structural walk of a map file's OpenVDB part (vdb_check.h). The layout walked is OpenVDB's file
// format as its version 10 reader reads it, for the grids crmap writes:
//
//   header      int64 magic, uint32 file version, uint32 × 2 library version, uint8 "has grid offsets",
//               36-byte UUID
//   metadata    uint32 count, then per entry: name and type name (uint32 length + bytes each), uint32
//               value size, the value
//   grids       int32 count, then per grid: its descriptor (name, type name, instance parent name; int64
//               grid, block and end positions), the grid at the grid position, the next descriptor at
//               its end position
//   grid        uint32 compression flags, metadata, transform (type name and its values), int32 buffer
//               count, the root (float background, uint32 tile and child counts, 17-byte tiles, then each
//               child: int32 × 3 origin and its subtree), then from the block position every leaf's values
//   node        child mask, value mask, the node's values (compressed, below), then each child in the
//               child mask's order; a leaf's topology is its value mask
//   values      int8 mask compression code, up to two inactive values, a selection mask, then the
//               stored values as one chunk: raw, or int64 size + zlib or blosc bytes (a size ≤ 0 marks
//               −size raw bytes)
#include "vdb_check.h"

#include <openvdb/version.h>
#include <zlib.h>

#include <algorithm>
#include <cstring>
#include <limits>
#include <vector>

#ifdef OPENVDB_USE_BLOSC
#include <blosc.h>
#endif

#include "crmap/errors.h"
#include "read_at.h"

namespace crmap {
namespace detail {
namespace {

constexpr std::int64_t kMagic = 0x56444220;  // OPENVDB_MAGIC
// Oldest file version read: the node-mask compression crmap's files have always used (every layout
// below assumes it); the newest is the one this OpenVDB writes.
constexpr std::uint32_t kOldestVersion = openvdb::OPENVDB_FILE_VERSION_NODE_MASK_COMPRESSION;
constexpr std::uint32_t kNewestVersion = openvdb::OPENVDB_FILE_VERSION;
constexpr std::uint32_t kZip = 0x1, kActiveMask = 0x2, kBlosc = 0x4;  // io::COMPRESS_*
// The float tree's node sizes: 2^(3·log2dim) values, masks of that many bits.
constexpr int kLog2Dim[3] = {5, 4, 3};  // upper internal node, lower internal node, leaf
constexpr int kLeafValues = 1 << (3 * kLog2Dim[2]);
constexpr int kChildSpan = 1 << (kLog2Dim[0] + kLog2Dim[1] + kLog2Dim[2]);  // a root child's edge in voxels

// Reads the file through a window of 1 MiB, never past `end`; every failure names the byte it was at.
class Cursor {
public:
    Cursor(int fd, std::uint64_t end, const std::string& path) : fd_(fd), end_(end), path_(path), window_(std::size_t(1) << 20) {}

    std::uint64_t pos() const { return pos_; }
    std::uint64_t left() const { return end_ - pos_; }
    std::uint64_t end() const { return end_; }

    [[noreturn]] void fail(const std::string& what) const {
        throw FormatError("load " + path_ + ": OpenVDB data, byte " + std::to_string(pos_) + ": " + what);
    }
    void seek(std::uint64_t to, const char* what) {
        if (to > end_) fail(std::string(what) + " is at byte " + std::to_string(to) + ", past the " + std::to_string(end_) + " bytes present");
        pos_ = to;
    }
    void read(void* dst, std::size_t n, const char* what) {
        need(n, what);
        auto* out = static_cast<char*>(dst);
        while (n > 0) {
            if (pos_ < start_ || pos_ >= start_ + filled_) refill();
            const std::size_t at = std::size_t(pos_ - start_);
            const std::size_t take = std::min(n, filled_ - at);
            std::memcpy(out, window_.data() + at, take);
            out += take, n -= take, pos_ += take;
        }
    }
    template <class T>
    T get(const char* what) {
        T v;
        read(&v, sizeof v, what);  // OpenVDB writes native byte order; crmap builds are little-endian
        return v;
    }
    void skip(std::uint64_t n, const char* what) {
        need(n, what);
        pos_ += n;
    }

private:
    void need(std::uint64_t n, const char* what) const {
        if (n > left()) fail(std::string(what) + " (" + std::to_string(n) + " bytes) runs past the end");
    }
    void refill() {
        start_ = pos_;
        filled_ = std::size_t(std::min<std::uint64_t>(window_.size(), end_ - pos_));
        if (!read_at(fd_, window_.data(), filled_, off_t(start_))) throw IoError("load " + path_ + ": read failed at byte " + std::to_string(start_));
    }

    int fd_;
    std::uint64_t end_;
    const std::string& path_;
    std::vector<char> window_;
    std::uint64_t start_ = 0;
    std::size_t filled_ = 0;
    std::uint64_t pos_ = 0;
};

// A string as OpenVDB's readString reads it: uint32 length, then that many bytes, which it zero-fills
// first. Strings of crmap's files are names and short descriptions; `max_bytes` bounds what is kept.
std::string read_string(Cursor& in, const char* what, std::size_t max_bytes = 4096) {
    const std::uint32_t n = in.get<std::uint32_t>(what);
    if (n > in.left()) in.fail(std::string(what) + " claims " + std::to_string(n) + " bytes; " + std::to_string(in.left()) + " are left");
    if (n > max_bytes) in.fail(std::string(what) + " claims " + std::to_string(n) + " bytes, more than the " + std::to_string(max_bytes) + " any crmap file holds");
    std::string s(n, '\0');
    in.read(s.data(), n, what);
    return s;
}

// Decompresses a chunk as OpenVDB's unzipFromStream / bloscFromStream do, into exactly `bytes` bytes;
// false if the chunk does not give exactly that.
bool zip_gives(const std::vector<char>& chunk, std::size_t bytes) {
    std::vector<unsigned char> out(bytes > 0 ? bytes : 1);
    uLongf got = uLongf(bytes);
    const int status = ::uncompress(out.data(), &got, reinterpret_cast<const Bytef*>(chunk.data()), uLong(chunk.size()));
    return status == Z_OK && got == bytes;
}

// The header of a blosc chunk of `chunk_bytes` bytes: blosc decompresses from its header's own
// compressed size, so that size must be the chunk's (else it would read past the chunk) and its
// uncompressed size the values'.
bool blosc_header_fits(const char* header, std::uint64_t chunk_bytes, std::size_t bytes) {
#ifdef OPENVDB_USE_BLOSC
    std::size_t nbytes = 0, cbytes = 0, blocksize = 0;
    ::blosc_cbuffer_sizes(header, &nbytes, &cbytes, &blocksize);
    return cbytes == chunk_bytes && nbytes == bytes && ::blosc_cbuffer_validate(header, std::size_t(chunk_bytes), &nbytes) == 0;
#else
    (void)header, (void)chunk_bytes, (void)bytes;
    return false;
#endif
}

// Whether a blosc chunk decompresses to exactly `bytes` bytes. `padded`: the chunk is one of
// OpenVDB's own array chunks (compression::bloscCompress), which pads an array shorter than 128 bytes
// to 128 with zeros, and whose reader accepts 128 bytes for an array of at most 128.
bool blosc_gives(const std::vector<char>& chunk, std::size_t bytes, bool padded = false) {
#ifdef OPENVDB_USE_BLOSC
    constexpr std::size_t kPadBytes = 128;  // compression::BLOSC_PAD_BYTES
    if (chunk.size() < BLOSC_MIN_HEADER_LENGTH) return false;
    std::size_t nbytes = 0, cbytes = 0, blocksize = 0;
    ::blosc_cbuffer_sizes(chunk.data(), &nbytes, &cbytes, &blocksize);
    const std::size_t holds = padded && bytes <= kPadBytes && nbytes == kPadBytes ? kPadBytes : bytes;
    if (!blosc_header_fits(chunk.data(), chunk.size(), holds)) return false;
    std::vector<char> out(holds + BLOSC_MAX_OVERHEAD);
    // An empty array is a chunk of its header alone, from which blosc returns 0, as for an error.
    return ::blosc_decompress_ctx(chunk.data(), out.data(), out.size(), 1) == int(holds);
#else
    (void)chunk, (void)bytes, (void)padded;
    return false;
#endif
}

// One chunk of `bytes` bytes as readData reads it under `compression`. With `decompress` the chunk is
// decompressed (tree nodes' values, where OpenVDB's failure would leak the node it reads); else its
// size and, for blosc, its header are checked.
void walk_chunk(Cursor& in, std::uint32_t compression, std::size_t bytes, bool decompress, const char* what) {
    if (!(compression & (kZip | kBlosc))) {
        in.skip(bytes, what);
        return;
    }
    const std::int64_t size = in.get<std::int64_t>(what);
    if (size <= 0) {
        // Raw bytes; OpenVDB checks the count itself, but the walk must know where the chunk ends.
        if (size == std::numeric_limits<std::int64_t>::min() || std::uint64_t(-size) != bytes)
            in.fail(std::string(what) + ": an uncompressed chunk of " + std::to_string(size) + " bytes where " + std::to_string(bytes) + " belong");
        in.skip(bytes, what);
        return;
    }
    if (std::uint64_t(size) > in.left())
        in.fail(std::string(what) + ": a compressed chunk claims " + std::to_string(size) + " bytes; " + std::to_string(in.left()) + " are left");
    const bool blosc = compression & kBlosc;
#ifndef OPENVDB_USE_BLOSC
    if (blosc) in.fail(std::string(what) + " is blosc-compressed, and this build's OpenVDB has no blosc");
#endif
    if (!decompress && !blosc) {
        in.skip(std::uint64_t(size), what);
        return;
    }
    if (!decompress) {
        char header[16];
        if (size < std::int64_t(sizeof header)) in.fail(std::string(what) + ": a blosc chunk of " + std::to_string(size) + " bytes is shorter than its header");
        const std::uint64_t at = in.pos();
        in.read(header, sizeof header, what);
        if (!blosc_header_fits(header, std::uint64_t(size), bytes))
            in.fail(std::string(what) + ": the blosc chunk's header does not describe " + std::to_string(size) + " bytes holding " + std::to_string(bytes));
        in.seek(at + std::uint64_t(size), what);
        return;
    }
    std::vector<char> chunk(static_cast<std::size_t>(size));
    in.read(chunk.data(), chunk.size(), what);
    if (!(blosc ? blosc_gives(chunk, bytes) : zip_gives(chunk, bytes)))
        in.fail(std::string(what) + ": the " + (blosc ? "blosc" : "zlib") + " chunk does not decompress to " + std::to_string(bytes) + " bytes");
}

int popcount(const std::uint64_t* words, std::size_t count) {
    int n = 0;
    for (std::size_t w = 0; w < count; ++w) n += __builtin_popcountll(words[w]);
    return n;
}

// A node's values as readCompressedValues reads them: `count` floats, `active` of them under the
// node's value mask.
void walk_values(Cursor& in, std::uint32_t compression, int count, int active, bool decompress, const char* what) {
    const std::int8_t code = in.get<std::int8_t>(what);
    if (code < 0 || code > 6) in.fail(std::string(what) + ": mask compression code " + std::to_string(int(code)) + " (0 to 6 exist)");
    if (code == 2 || code == 4 || code == 5) in.skip(sizeof(float), what);  // one inactive value
    if (code == 5) in.skip(sizeof(float), what);                            // and a second one
    if (code == 3 || code == 4 || code == 5) in.skip(std::uint64_t(count) / 8, what);  // the selection mask
    const int stored = (compression & kActiveMask) && code != 6 ? active : count;
    walk_chunk(in, compression, std::size_t(stored) * sizeof(float), decompress, what);
}

std::vector<std::uint64_t> read_mask(Cursor& in, int bits, const char* what) {
    std::vector<std::uint64_t> mask(std::size_t(bits) / 64);
    in.read(mask.data(), mask.size() * 8, what);
    return mask;
}

bool bit(const std::vector<std::uint64_t>& mask, int i) { return (mask[std::size_t(i) >> 6] >> (i & 63)) & 1u; }

// The topology of an internal node at `level` (0 the upper, 1 the lower) and everything below it; each
// leaf's value mask (8 words) goes to `leaf_masks`, in the order readBuffers visits the leaves.
void walk_node(Cursor& in, std::uint32_t compression, int level, std::vector<std::uint64_t>& leaf_masks) {
    const int bits = 1 << (3 * kLog2Dim[level]);
    const char* what = level == 0 ? "an upper internal node" : "a lower internal node";
    const auto child_mask = read_mask(in, bits, what);
    const auto value_mask = read_mask(in, bits, what);
    walk_values(in, compression, bits, popcount(value_mask.data(), value_mask.size()), true, what);
    for (int i = 0; i < bits; ++i) {
        if (!bit(child_mask, i)) continue;
        if (level == 0) {
            walk_node(in, compression, 1, leaf_masks);
        } else {
            const auto mask = read_mask(in, kLeafValues, "a leaf's value mask");
            leaf_masks.insert(leaf_masks.end(), mask.begin(), mask.end());
        }
    }
}

// A metadata map (MetaMap::readMeta). Every value's type must be one OpenVDB reads by its declared
// size or as this walk reads it: OpenVDB reads a fixed-size type's sizeof(T) bytes whatever size the
// stream declares, so a declared size that differs would put the walk and OpenVDB at different bytes.
// `leaf_counts` receives the entry counts of delayed-load metadata (one entry per leaf).
void walk_metadata(Cursor& in, const char* where, std::vector<std::uint32_t>& leaf_counts) {
    const std::uint32_t count = in.get<std::uint32_t>("a metadata count");
    if (count > in.left() / 12) in.fail(std::string(where) + " claims " + std::to_string(count) + " metadata entries; the bytes left hold fewer");
    struct Fixed {
        const char* type;
        std::uint32_t bytes;
    };
    static const Fixed fixed[] = {{"bool", 1},  {"int32", 4}, {"int64", 8},  {"float", 4},
                                  {"double", 8}, {"vec3i", 12}, {"vec3s", 12}, {"vec3d", 24}};
    for (std::uint32_t e = 0; e < count; ++e) {
        const std::string name = read_string(in, "a metadata name");
        const std::string type = read_string(in, "a metadata type name");
        const std::uint32_t size = in.get<std::uint32_t>("a metadata value size");
        if (size > in.left())
            in.fail(std::string(where) + " metadata '" + name + "' claims " + std::to_string(size) + " bytes; " + std::to_string(in.left()) + " are left");
        const std::uint64_t value_end = in.pos() + size;
        if (type == "string") {
            in.skip(size, "a string metadata value");
            continue;
        }
        if (type == "__delayedload") {
            // DelayedLoadMetadata::readValue: uint32 entries (one per leaf), then two arrays, an int8
            // mask code and an int64 compressed size per entry, each as uint32 stored bytes and, if
            // that is 0, the raw array, else a blosc chunk of that many bytes (stored bytes 0xFFFFFFFF
            // for the second: no sizes); what remains of the value is skipped. It zero-fills both
            // arrays at the declared entry count, which must therefore be the grid's leaf count
            // (checked after the topology).
            if (size > 0) {
                // OpenVDB reads on past the declared size if the fields need more: every field must lie within it.
                auto room = [&](std::uint64_t bytes) {
                    if (in.pos() > value_end || bytes > value_end - in.pos())
                        in.fail("delayed-load metadata '" + name + "' runs past its declared " + std::to_string(size) + " bytes");
                };
                room(4);
                const std::uint32_t entries = in.get<std::uint32_t>("delayed-load metadata");
                // Each leaf takes 128 bytes of the file at least (its value mask in the topology and again
                // before its values): a bound before the arrays are decompressed, the exact count later.
                if (entries > in.end() / 128) in.fail("delayed-load metadata claims " + std::to_string(entries) + " leaves; the file cannot hold them");
                leaf_counts.push_back(entries);
                const std::size_t element[2] = {1, 8};
                for (int a = 0; a < 2; ++a) {
                    room(4);
                    const std::uint32_t stored = in.get<std::uint32_t>("delayed-load metadata");
                    if (a == 1 && stored == 0xFFFFFFFFu) break;
                    const std::size_t raw = std::size_t(entries) * element[a];
                    room(stored == 0 ? raw : stored);
                    if (stored == 0) {
                        in.skip(raw, "delayed-load metadata");
                        continue;
                    }
                    std::vector<char> chunk(stored);
                    in.read(chunk.data(), chunk.size(), "delayed-load metadata");
                    if (!blosc_gives(chunk, raw, true)) in.fail("delayed-load metadata: an array does not decompress to " + std::to_string(raw) + " bytes");
                }
                in.seek(value_end, "the end of delayed-load metadata");  // OpenVDB skips the rest
            }
            continue;
        }
        bool known = false;
        for (const Fixed& f : fixed)
            if (type == f.type) {
                if (size != f.bytes)
                    in.fail(std::string(where) + " metadata '" + name + "' of type " + type + " declares " + std::to_string(size) + " bytes, not " + std::to_string(f.bytes));
                known = true;
            }
        if (!known) in.fail(std::string(where) + " metadata '" + name + "' has type '" + type + "', which crmap's map files never hold");
        unsigned char value[24];
        in.read(value, size, "a metadata value");
        // A grid saved as half floats has its values read as 16-bit halves: a layout crmap never writes.
        if (name == "is_saved_as_half_float" && (type != "bool" || value[0] != 0))
            in.fail(std::string(where) + " is stored as half floats; crmap writes full floats");
    }
}

// One grid, from its grid position to its end position.
void walk_grid(Cursor& in, const std::string& name, std::uint64_t block_pos, std::uint64_t end_pos) {
    const std::uint32_t compression = in.get<std::uint32_t>("a grid's compression flags");
    if (compression & ~(kZip | kActiveMask | kBlosc)) in.fail("grid '" + name + "' has unknown compression flags " + std::to_string(compression));
    std::vector<std::uint32_t> leaf_counts;
    walk_metadata(in, ("grid '" + name + "'").c_str(), leaf_counts);
    const std::string map_type = read_string(in, "a transform's map type");
    if (map_type != "UniformScaleMap") in.fail("grid '" + name + "' has a transform of type '" + map_type + "'; crmap writes UniformScaleMap");
    in.skip(5 * 3 * sizeof(double), "a UniformScaleMap");  // scale, voxel size, inverse scale, 1/s², 1/(2s)
    if (in.get<std::int32_t>("a tree's buffer count") != 1) in.fail("grid '" + name + "': a tree's buffer count is not 1");
    in.skip(sizeof(float), "a root's background");
    const std::uint32_t tiles = in.get<std::uint32_t>("a root's tile count");
    const std::uint32_t children = in.get<std::uint32_t>("a root's child count");
    constexpr std::uint64_t kTileBytes = 3 * 4 + sizeof(float) + 1;
    if (tiles > in.left() / kTileBytes) in.fail("grid '" + name + "' claims " + std::to_string(tiles) + " root tiles; the bytes left hold fewer");
    in.skip(std::uint64_t(tiles) * kTileBytes, "a root's tiles");
    constexpr std::size_t kMaskWords = kLeafValues / 64;
    std::vector<std::uint64_t> leaf_masks;  // kMaskWords a leaf: at most the bytes each took in the file
    std::int32_t last[3] = {0, 0, 0};
    for (std::uint32_t c = 0; c < children; ++c) {
        std::int32_t origin[3];
        in.read(origin, sizeof origin, "a root child's origin");
        for (std::int32_t v : origin)
            if (v % kChildSpan != 0) in.fail("grid '" + name + "': a root child's origin is not a multiple of " + std::to_string(kChildSpan));
        // OpenVDB keeps the root's children in a map by origin and reads their buffers in the map's
        // order, and a child at an origin already taken would be dropped without being freed: the
        // origins must come in ascending order, as OpenVDB writes them.
        if (c > 0 && !std::lexicographical_compare(last, last + 3, origin, origin + 3))
            in.fail("grid '" + name + "': the root's children are not in ascending order of their origins");
        std::memcpy(last, origin, sizeof last);
        walk_node(in, compression, 0, leaf_masks);
    }
    const std::size_t leaves = leaf_masks.size() / kMaskWords;
    if (in.pos() != block_pos) in.fail("grid '" + name + "': its topology ends at byte " + std::to_string(in.pos()) + ", not at its block position " + std::to_string(block_pos));
    for (std::uint32_t n : leaf_counts)
        if (n != leaves)
            in.fail("grid '" + name + "': delayed-load metadata for " + std::to_string(n) + " leaves in a tree of " + std::to_string(leaves));
    for (std::size_t l = 0; l < leaves; ++l) {
        // A leaf's buffer repeats its value mask; OpenVDB reads the values under the topology's (it seeks
        // over this one), so the two must agree for the stored count to be the same either way.
        std::uint64_t mask[kMaskWords];
        in.read(mask, sizeof mask, "a leaf's value mask");
        if (std::memcmp(mask, &leaf_masks[kMaskWords * l], sizeof mask) != 0) in.fail("grid '" + name + "': a leaf's value mask differs from its topology's");
        walk_values(in, compression, kLeafValues, popcount(mask, kMaskWords), false, "a leaf's values");
    }
    if (in.pos() != end_pos) in.fail("grid '" + name + "': its values end at byte " + std::to_string(in.pos()) + ", not at its end position " + std::to_string(end_pos));
}

}  // namespace

void check_vdb_structure(int fd, std::uint64_t length, const std::string& path) {
    Cursor in(fd, length, path);
    if (in.get<std::int64_t>("the OpenVDB magic number") != kMagic) in.fail("not an OpenVDB file (magic number)");
    const std::uint32_t version = in.get<std::uint32_t>("the file version");
    if (version < kOldestVersion || version > kNewestVersion)
        in.fail("file version " + std::to_string(version) + "; this build reads " + std::to_string(kOldestVersion) + " to " + std::to_string(kNewestVersion));
    in.skip(8, "the library version");
    if (in.get<std::uint8_t>("the grid offsets flag") != 1) in.fail("the file has no grid offsets; crmap writes them");
    // OpenVDB parses the UUID as formatted text, skipping blanks between its characters: only the
    // canonical 36 characters (hex digits, hyphens after the 8th, 12th, 16th and 20th) take 36 bytes.
    char uuid[36];
    in.read(uuid, sizeof uuid, "the file's UUID");
    for (int i = 0; i < 36; ++i) {
        const bool hyphen = i == 8 || i == 13 || i == 18 || i == 23;
        const char c = uuid[i];
        if (hyphen ? c != '-' : !((c >= '0' && c <= '9') || (c >= 'a' && c <= 'f') || (c >= 'A' && c <= 'F')))
            in.fail("the file's UUID is not 36 characters of canonical form");
    }
    std::vector<std::uint32_t> none;
    walk_metadata(in, "the file", none);
    if (!none.empty()) in.fail("the file's metadata holds delayed-load metadata, which belongs to grids");
    const std::int32_t grids = in.get<std::int32_t>("the grid count");
    if (grids < 0 || std::uint64_t(grids) > in.left() / 36) in.fail("the file claims " + std::to_string(grids) + " grids; the bytes left hold fewer");
    for (std::int32_t g = 0; g < grids; ++g) {
        const std::string name = read_string(in, "a grid's name");
        const std::string type = read_string(in, "a grid's type name");
        if (type != "Tree_float_5_4_3")
            in.fail("grid '" + name + "' has type '" + type + "'; crmap's map files hold float grids (Tree_float_5_4_3), stored as full floats");
        if (!read_string(in, "a grid's instance parent").empty()) in.fail("grid '" + name + "' is an instance of another grid; crmap writes none");
        const std::int64_t grid_pos = in.get<std::int64_t>("a grid's position");
        const std::int64_t block_pos = in.get<std::int64_t>("a grid's block position");
        const std::int64_t end_pos = in.get<std::int64_t>("a grid's end position");
        if (std::uint64_t(grid_pos) != in.pos() || block_pos < grid_pos || end_pos < block_pos || std::uint64_t(end_pos) > length)
            in.fail("grid '" + name + "' claims positions " + std::to_string(grid_pos) + ", " + std::to_string(block_pos) + " and " + std::to_string(end_pos) +
                    " that do not follow its descriptor in order within the " + std::to_string(length) + " bytes");
        walk_grid(in, name, std::uint64_t(block_pos), std::uint64_t(end_pos));
    }
}

}  // namespace detail
}  // namespace crmap
