// Map storage, queries and files: conventions, validation, bit-exact save/load, and rejection of bad
// files without a crash or a half-loaded map.
#include <gtest/gtest.h>
#include <openvdb/openvdb.h>

#include <cmath>
#include <cstdio>
#include <dirent.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>
#include <fstream>
#include <iterator>
#include <random>
#include <functional>

#include <zstd.h>

#include "crmap/errors.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/hku.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/scene.h"
#include "test_support.h"

namespace {

using crmap::ConfigError;
using crmap::FormatError;
using crmap::IoError;
using crmap::Map;
using crmap::MapOptions;
using crmap::PointSpan;
using crmap::VoxelState;

// A small mapped room: a few scans of the analytic scene.
Map mapped_room(int levels = 50, double voxel = 0.1) {
    MapOptions o;
    o.levels = levels;
    o.voxel_size_m = voxel;
    Map map(o);
    crmap::Integrator integ(map);
    const auto scene = crmap::sensors::Scene::box_room_with_pillar();
    crmap::sensors::SimulatedLidar lidar;
    lidar.rays_azimuth = 120;
    lidar.rays_elevation = 8;
    crmap::sensors::LidarModel model;
    for (int k = 0; k < 3; ++k) {
        const crmap::Vec3 o{-1.0 + 0.5 * k, -1.0, 1.2};
        const auto pts = lidar.scan(scene, o, std::uint64_t(k));
        crmap::sensors::integrate_points(integ, PointSpan(pts.data(), pts.size() / 3), o, model);
    }
    return map;
}

std::string read_bytes(const std::string& path) {
    std::ifstream in(path, std::ios::binary);
    return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

void write_bytes(const std::string& path, const std::string& bytes) {
    std::ofstream out(path, std::ios::binary | std::ios::trunc);
    out.write(bytes.data(), std::streamsize(bytes.size()));
}

std::size_t files_in(const std::string& dir) {
    std::size_t n = 0;
    if (DIR* d = ::opendir(dir.c_str())) {
        while (dirent* e = ::readdir(d))
            if (std::string(e->d_name) != "." && std::string(e->d_name) != "..") ++n;
        ::closedir(d);
    }
    return n;
}

TEST(MapOptions, RejectsBadValuesByName) {
    auto expect_bad = [](MapOptions o, const char* name) {
        try {
            Map m(o);
            ADD_FAILURE() << "accepted bad " << name;
        } catch (const ConfigError& e) {
            EXPECT_NE(std::string(e.what()).find(name), std::string::npos) << e.what();
        }
    };
    MapOptions o;
    o.voxel_size_m = 0.0;
    expect_bad(o, "voxel_size_m");
    o.voxel_size_m = std::nan("");
    expect_bad(o, "voxel_size_m");
    o = MapOptions{};
    o.levels = 1;
    expect_bad(o, "levels");
    o.levels = 257;
    expect_bad(o, "levels");
    o = MapOptions{};
    o.prior_mean = 1.0;
    expect_bad(o, "prior_mean");
    o = MapOptions{};
    o.prior_strength = -1.0;
    expect_bad(o, "prior_strength");
    o = MapOptions{};
    o.state.free_probability = 0.9;
    expect_bad(o, "free_probability");
}

TEST(Map, CellCentredIndexConvention) {
    MapOptions o;
    o.voxel_size_m = 0.1;
    Map map(o);
    // Voxel i covers [(i − ½)s, (i + ½)s).
    EXPECT_EQ(map.index_of({0.0, 0.0499, -0.0499}), (crmap::VoxelIndex{0, 0, 0}));
    EXPECT_EQ(map.index_of({0.05, -0.0501, 0.1}), (crmap::VoxelIndex{1, -1, 1}));
    const auto c = map.center_of({3, -2, 7});
    EXPECT_DOUBLE_EQ(c.x, 0.30000000000000004);
    EXPECT_DOUBLE_EQ(c.y, -0.2);
    EXPECT_DOUBLE_EQ(c.z, 0.7000000000000001);
    EXPECT_THROW(map.index_of({std::nan(""), 0, 0}), ConfigError);
    EXPECT_THROW(map.index_of({1e12, 0, 0}), ConfigError);
}

TEST(Map, NeverSeenSpaceReportsThePrior) {
    Map map;
    const double pts[] = {1.0, 2.0, 3.0, -100.0, 5.0, 0.0};
    float mean[2], std_[2];
    VoxelState st[2];
    std::vector<float> belief(2 * 50);
    map.mean(PointSpan(pts, 2), mean);
    map.std(PointSpan(pts, 2), std_);
    map.state(PointSpan(pts, 2), st);
    map.belief(PointSpan(pts, 2), belief.data());
    for (int n = 0; n < 2; ++n) {
        EXPECT_EQ(mean[n], map.prior_mean());
        EXPECT_EQ(std_[n], map.prior_std());
        EXPECT_EQ(st[n], VoxelState::Unknown);
    }
    for (int n = 0; n < 2; ++n)
        for (int j = 0; j < 50; ++j) EXPECT_EQ(belief[std::size_t(n * 50 + j)], map.prior_belief()[std::size_t(j)]);
    EXPECT_EQ(map.num_voxels(), 0u);
}

TEST(Map, BadQueryPointsThrowAndWriteNothing) {
    Map map;
    const double pts[] = {0.0, 0.0, 0.0, 1.0, std::numeric_limits<double>::infinity(), 0.0};
    float out[2] = {-1.0f, -1.0f};
    try {
        map.mean(PointSpan(pts, 2), out);
        ADD_FAILURE() << "no error";
    } catch (const ConfigError& e) {
        EXPECT_EQ(std::string(e.what()).rfind("point 1 of 2: ", 0), 0u) << e.what();  // which point
    }
    EXPECT_EQ(out[0], -1.0f);
}

// A moved-from map may be assigned to or destroyed; anything else is a ConfigError, not a crash.
TEST(Map, AMovedFromMapIsRefusedUntilAssigned) {
    Map a = mapped_room();
    const auto before = crmap_test::snapshot(a);
    Map b(std::move(a));
    EXPECT_TRUE(crmap_test::snapshot(b) == before);
    const double p[] = {0.5, 0.0, 1.2};
    float out = -1.0f;
    EXPECT_THROW(a.num_voxels(), ConfigError);  // NOLINT(bugprone-use-after-move): the point of the test
    EXPECT_THROW(a.mean(PointSpan(p, 1), &out), ConfigError);
    EXPECT_THROW(Map copy(a), ConfigError);
    crmap::Integrator integ(a);
    EXPECT_THROW(crmap::sensors::integrate_points(integ, PointSpan(p, 1), {0.0, 0.0, 1.2}, crmap::sensors::LidarModel{}), ConfigError);
    EXPECT_EQ(out, -1.0f);
    a = b;
    EXPECT_TRUE(crmap_test::snapshot(a) == before);
}

// A null belief is a ConfigError wherever a belief is taken, not a crash.
TEST(Map, NullBeliefsAreRefused) {
    Map map;
    EXPECT_THROW(map.set_belief({{0, 0, 0}}, nullptr), crmap::ConfigError);
    EXPECT_THROW(map.classify(nullptr, 0.1f, map.options().state), crmap::ConfigError);
    EXPECT_EQ(map.num_voxels(), 0u);
}

// set_belief keeps the voxel budget as integration does: new voxels beyond it are refused whole.
TEST(Map, SetBeliefKeepsTheVoxelBudget) {
    MapOptions o;
    o.max_voxels = 2;
    Map map(o);
    std::vector<float> belief(std::size_t(map.levels()), 1.0f);
    EXPECT_THROW(map.set_belief({{0, 0, 0}, {1, 0, 0}, {2, 0, 0}}, belief.data()), crmap::CapacityError);
    EXPECT_EQ(map.num_voxels(), 0u);
    map.set_belief({{0, 0, 0}, {1, 0, 0}, {1, 0, 0}}, belief.data());
    EXPECT_EQ(map.num_voxels(), 2u);
    map.set_belief({{1, 0, 0}}, belief.data());  // stored already: no new voxel
    EXPECT_THROW(map.set_belief({{5, 0, 0}}, belief.data()), crmap::CapacityError);
    EXPECT_EQ(map.num_voxels(), 2u);
}

TEST(Map, CopyIsDeep) {
    Map a = mapped_room();
    Map b = a;
    const auto before = crmap_test::snapshot(a);
    crmap::Integrator integ(b);
    crmap::sensors::LidarModel model;
    const double p[] = {0.5, 0.0, 1.2};
    crmap::sensors::integrate_points(integ, PointSpan(p, 1), {0.0, 0.0, 1.2}, model);
    EXPECT_TRUE(crmap_test::snapshot(a) == before);
    EXPECT_FALSE(crmap_test::snapshot(b) == before);
}

TEST(Map, MemoryAccountingCoversThePool) {
    Map map = mapped_room();
    EXPECT_GT(map.num_voxels(), 1000u);
    // At least the beliefs themselves: a histogram of 50 floats for each voxel that has one, a compact
    // record for each voxel that is one (the lean tier, on by default), and the cached mean of every voxel.
    const std::size_t histograms = map.num_voxels() - map.num_compact_voxels();
    EXPECT_GT(histograms, 0u);
    const crmap::MemoryUsage u = map.memory_usage();
    EXPECT_GE(u.belief_bytes, histograms * 50 * sizeof(float));
    EXPECT_LT(u.belief_bytes, histograms * 50 * sizeof(float) + 4096);  // whole pages, no more
    EXPECT_GE(u.compact_bytes, map.num_compact_voxels() * sizeof(crm_compact));
    EXPECT_GE(u.cache_bytes, map.num_voxels() * sizeof(float));
    EXPECT_EQ(map.memory_bytes(), u.total());
}

TEST(MapFile, SaveLoadIsBitExact) {
    const std::string dir = crmap_test::temp_dir("roundtrip");
    for (int levels : {50, 7}) {
        Map map = mapped_room(levels, 0.15);
        const std::string path = dir + "/map.vdb";
        map.save(path);
        const Map back = Map::load(path);
        EXPECT_EQ(back.levels(), levels);
        EXPECT_EQ(back.voxel_size_m(), 0.15);
        EXPECT_EQ(back.num_voxels(), map.num_voxels());
        EXPECT_TRUE(crmap_test::snapshot(back) == crmap_test::snapshot(map));
        EXPECT_EQ(back.prior_belief(), map.prior_belief());
        // Saving again over the same path replaces the file atomically and leaves no temporary file.
        back.save(path);
        EXPECT_EQ(files_in(dir), 1u);
        std::remove(path.c_str());
    }
}

TEST(MapFile, BeliefsARoundingAboveOneLoadBack) {
    // Float normalisation can leave the mass that holds nearly all of a belief at 1 + 2^-23: at 2 levels
    // the cpu backend does so on the first HKU keyframe at 0.2 m. Such a map must load back as it was.
    const std::string dir = crmap_test::data_dir() + "/lidar3d_hku1";
    if (!crmap_test::exists(dir)) GTEST_SKIP() << "real data not found at " << dir;
    const auto seq = crmap::sensors::HkuSequence::open(dir);
    MapOptions o;
    o.levels = 2;
    o.voxel_size_m = 0.2;
    o.compact_tolerance = 0.0;
    Map map(o);
    {
        crmap::IntegratorOptions io;
        io.backend = crmap::Backend::Cpu;
        crmap::Integrator integ(map, io);
        const auto cloud = seq.points_world(0);
        crmap::sensors::integrate_points(integ, PointSpan(cloud.xyz.data(), cloud.size()), seq[0].origin_world,
                                         crmap::sensors::LidarModel{});
    }
    std::size_t above_one = 0;
    map.for_each_voxel([&](const crmap::VoxelView& v) {
        for (int j = 0; j < map.levels(); ++j) above_one += v.belief[j] > 1.0f;
    });
    const std::string path = crmap_test::temp_dir("above_one") + "/map.vdb";
    map.save(path);
    const Map back = Map::load(path);
    EXPECT_TRUE(crmap_test::snapshot(back) == crmap_test::snapshot(map));
    // Every backend and architecture computes these bits alike (scripts/arm64-check); if a change to the
    // belief pass stops making such masses here, this test no longer covers its case and says so.
    EXPECT_GT(above_one, 0u) << "no mass above 1 arose: find another map that makes one";
}

TEST(MapFile, StandardOpenVdbReadersSeeMeanAndStd) {
    const std::string dir = crmap_test::temp_dir("vdb");
    const Map map = mapped_room();
    const std::string path = dir + "/map.vdb";
    map.save(path);
    openvdb::initialize();
    openvdb::io::File file(path);
    file.open(false);
    auto mean = openvdb::gridPtrCast<openvdb::FloatGrid>(file.readGrid("occupancy_mean"));
    auto sd = openvdb::gridPtrCast<openvdb::FloatGrid>(file.readGrid("occupancy_std"));
    ASSERT_TRUE(mean && sd);
    EXPECT_EQ(mean->activeVoxelCount(), map.num_voxels());
    EXPECT_DOUBLE_EQ(mean->voxelSize()[0], 0.1);
    auto acc = mean->getConstAccessor();
    auto sacc = sd->getConstAccessor();
    map.for_each_voxel([&](const crmap::VoxelView& v) {
        const openvdb::Coord c(v.index.i, v.index.j, v.index.k);
        EXPECT_EQ(acc.getValue(c), v.mean);
        EXPECT_EQ(sacc.getValue(c), v.std);
    });
    std::remove(path.c_str());
}

TEST(MapFile, TruncatedOrCorruptFilesAreRejected) {
    const std::string dir = crmap_test::temp_dir("corrupt");
    const std::string good = dir + "/good.vdb", bad = dir + "/bad.vdb";
    mapped_room(7).save(good);
    const std::string bytes = read_bytes(good);
    std::mt19937_64 rng(4);
    // Truncations everywhere, including inside the trailer.
    for (std::size_t cut : {std::size_t(0), std::size_t(1), std::size_t(8), std::size_t(100), bytes.size() / 3,
                            bytes.size() / 2, bytes.size() - 25, bytes.size() - 24, bytes.size() - 1}) {
        write_bytes(bad, bytes.substr(0, cut));
        EXPECT_THROW(Map::load(bad), FormatError) << "cut at " << cut;
    }
    // Single flipped bits anywhere.
    for (int trial = 0; trial < 60; ++trial) {
        std::string b = bytes;
        const std::size_t at = std::size_t(rng() % b.size());
        b[at] = char(b[at] ^ char(1 << (rng() % 8)));
        write_bytes(bad, b);
        EXPECT_THROW(Map::load(bad), FormatError) << "flip at " << at;
    }
    // Extra bytes.
    write_bytes(bad, bytes + "x");
    EXPECT_THROW(Map::load(bad), FormatError);
    // Not a file, not there.
    EXPECT_THROW(Map::load(dir + "/missing.vdb"), IoError);
    EXPECT_THROW(Map::load(dir), IoError);
}

// A version 4 map file taken apart (engine/src/map_io.cpp, the belief section): the OpenVDB part, the
// section header, and each chunk's counts and decompressed bytes: a tag per voxel padded to 8 bytes,
// the histogram records, the compact records.
struct SectionFile {
    struct Chunk {
        std::uint32_t voxels = 0, histograms = 0;
        std::string raw;
        std::size_t histograms_at() const { return (voxels + 7) / 8 * 8; }
    };
    std::string vdb, header;
    std::vector<Chunk> chunks;
};

void put_le(std::string& b, std::uint64_t v, int bytes) {
    for (int i = 0; i < bytes; ++i) b.push_back(char((v >> (8 * i)) & 0xFF));
}

SectionFile take_apart(const std::string& file) {
    SectionFile f;
    const std::size_t end = file.size() - 24 - 16;  // before the footer
    EXPECT_EQ(file.substr(end + 8, 8), "crmapBE4");
    const std::size_t start = std::size_t(crmap_test::section_offset(file));
    f.vdb = file.substr(0, start);
    f.header = file.substr(start, 32);
    EXPECT_EQ(f.header.substr(0, 8), "crmapBS4");
    for (std::size_t at = start + 32; at < end;) {
        SectionFile::Chunk c;
        c.voxels = std::uint32_t(crmap_test::little_endian(file, at, 4));
        c.histograms = std::uint32_t(crmap_test::little_endian(file, at + 4, 4));
        const std::size_t packed_bytes = std::size_t(crmap_test::little_endian(file, at + 8, 4));
        const std::string frame = file.substr(at + 12, packed_bytes);
        c.raw.resize(std::size_t(ZSTD_getFrameContentSize(frame.data(), frame.size())));
        EXPECT_EQ(ZSTD_decompress(c.raw.data(), c.raw.size(), frame.data(), frame.size()), c.raw.size());
        f.chunks.push_back(c);
        at += 12 + packed_bytes;
    }
    return f;
}

// The file of `f`, its chunks compressed afresh, with a valid trailer. `edit_chunk` may change a chunk's
// three counts (voxels, histograms, compressed bytes) and its frame as written; `footer_xor` flips bits
// of the footer's offset.
std::string put_together(const SectionFile& f,
                         const std::function<void(std::size_t, std::uint32_t*, std::string&)>& edit_chunk = nullptr,
                         std::uint64_t footer_xor = 0) {
    std::string body = f.vdb + f.header;
    for (std::size_t i = 0; i < f.chunks.size(); ++i) {
        const auto& c = f.chunks[i];
        std::string frame(ZSTD_compressBound(c.raw.size()), '\0');
        frame.resize(ZSTD_compress(frame.data(), frame.size(), c.raw.data(), c.raw.size(), 1));
        std::uint32_t counts[3] = {c.voxels, c.histograms, std::uint32_t(frame.size())};
        if (edit_chunk) edit_chunk(i, counts, frame);
        for (std::uint32_t v : counts) put_le(body, v, 4);
        body += frame;
    }
    put_le(body, f.vdb.size() ^ footer_xor, 8);
    body += "crmapBE4";
    return crmap_test::with_map_trailer(body);
}

TEST(MapFile, OpenVdbPartsRewrittenUnderEveryCompressionLoad) {
    // An OpenVDB built without blosc (as on some Jetson images) writes zlib chunks or raw values, and any
    // OpenVDB tool may rewrite a map's grids; the check before OpenVDB's reader (vdb_check.cpp) walks
    // each compression as OpenVDB writes it. The map's OpenVDB part is rewritten by OpenVDB under every
    // combination of zlib, blosc and active-mask compression, behind the same belief section, and the
    // file must load as the map that was saved.
    const std::string dir = crmap_test::temp_dir("rewrite"), path = dir + "/map.vdb", part = dir + "/part.vdb";
    const Map map = mapped_room(8, 0.2);
    map.save(path);
    const SectionFile f = take_apart(read_bytes(path));
    openvdb::initialize();
    namespace io = openvdb::io;
    const std::uint32_t zip = io::COMPRESS_ZIP, blosc = io::COMPRESS_BLOSC, mask = io::COMPRESS_ACTIVE_MASK;
    for (const std::uint32_t compression : {0u, zip, mask, zip | mask, blosc, blosc | mask}) {
        SCOPED_TRACE("compression " + std::to_string(compression));
        {
            io::File in(path);
            in.open(false);
            const auto grids = in.getGrids();
            const auto meta = in.getMetadata();
            in.close();
            io::File out(part);
            out.setCompression(compression);
            out.write(*grids, *meta);
        }
        SectionFile rewritten = f;
        rewritten.vdb = read_bytes(part);
        // The first grid's compression flags (at its position, which its descriptor gives) are the asked ones.
        const std::string descriptor =
            crmap_test::vdb_string("occupancy_mean") + crmap_test::vdb_string("Tree_float_5_4_3") + crmap_test::vdb_string("");
        const std::size_t at = rewritten.vdb.find(descriptor);
        ASSERT_NE(at, std::string::npos);
        const std::size_t grid_pos = std::size_t(crmap_test::little_endian(rewritten.vdb, at + descriptor.size(), 8));
        EXPECT_EQ(crmap_test::little_endian(rewritten.vdb, grid_pos, 4), compression);
        const std::string crafted = dir + "/crafted.vdb";
        std::ofstream(crafted, std::ios::binary | std::ios::trunc) << put_together(rewritten);
        EXPECT_TRUE(crmap_test::snapshot(Map::load(crafted)) == crmap_test::snapshot(map));
    }
}

TEST(MapFile, BeliefSectionsRoundTripInChunks) {
    // Maps of more voxels than a chunk holds, of none, and of an odd count of float16 histograms (their
    // records then follow an odd count of tags: the padding keeps them aligned) come back bit for bit.
    const std::string dir = crmap_test::temp_dir("chunks"), path = dir + "/map.vdb";
    const Map large = mapped_room(50, 0.04);
    large.save(path);
    EXPECT_TRUE(crmap_test::snapshot(Map::load(path)) == crmap_test::snapshot(large));
    const SectionFile f = take_apart(read_bytes(path));
    EXPECT_GE(f.chunks.size(), 2u) << large.num_voxels() << " voxels";
    std::size_t voxels = 0, histograms = 0;
    for (const auto& c : f.chunks) voxels += c.voxels, histograms += c.histograms;
    EXPECT_EQ(voxels, large.num_voxels());
    EXPECT_EQ(histograms, large.num_voxels() - large.num_compact_voxels());
    EXPECT_EQ(put_together(f), read_bytes(path));  // the parts are all there is

    MapOptions exact_f16;
    exact_f16.storage = crmap::BeliefStorage::Float16;
    exact_f16.compact_tolerance = 0.0;
    for (const MapOptions& o : {MapOptions(), exact_f16}) {
        Map map(o);
        map.save(path);
        const Map empty = Map::load(path);
        EXPECT_EQ(empty.num_voxels(), 0u);
        EXPECT_EQ(empty.options().storage, o.storage);
        std::vector<float> belief(std::size_t(map.levels()));
        for (std::size_t j = 0; j < belief.size(); ++j) belief[j] = 1.0f + float(j % 7);
        map.set_belief({{1, 2, 3}, {-4, 5, 6}, {7, -8, 9}}, belief.data());
        map.save(path);
        EXPECT_TRUE(crmap_test::snapshot(Map::load(path)) == crmap_test::snapshot(map));
    }
}

TEST(MapFile, HostileBeliefSectionsAreRefusedByName) {
    // A belief section that contradicts the map it belongs to, in any field, is a FormatError that says
    // what is wrong. The file's checksum is valid: these are files written to deceive, not damaged ones.
    const std::string dir = crmap_test::temp_dir("section");
    const std::string good = dir + "/good.vdb", bad = dir + "/bad.vdb";
    const Map map = mapped_room(50, 0.04);
    map.save(good);
    const SectionFile f = take_apart(read_bytes(good));
    auto refused = [&](const std::string& file, const std::string& why) {
        write_bytes(bad, file);
        crmap_test::expect_load_refused(bad, why);
    };
    // A chunk with both kinds of record: the edits below go there.
    std::size_t k = 0;
    while (k < f.chunks.size() && !(f.chunks[k].histograms > 0 && f.chunks[k].histograms < f.chunks[k].voxels)) ++k;
    ASSERT_LT(k, f.chunks.size());
    const SectionFile::Chunk& mixed = f.chunks[k];
    const std::size_t histogram_at = mixed.histograms_at();
    const std::size_t compact_at = histogram_at + std::size_t(mixed.histograms) * 50 * sizeof(float);
    const std::size_t first_compact = mixed.raw.find(char(1));
    ASSERT_LT(first_compact, mixed.voxels);
    auto with_float = [&](std::size_t at, float value) {
        SectionFile g = f;
        g.chunks[k].raw.replace(at, sizeof value, reinterpret_cast<const char*>(&value), sizeof value);
        return put_together(g);
    };
    // Records that hold no belief: a mass that is no probability; compact records whose count of passes
    // is negative, whose sums are not finite, whose line is out of its range (the lines follow the six
    // sums: passes, tilt1, tilt2, odds1, odds2, odds3).
    refused(with_float(histogram_at, -0.25f), "belief mass 0 of voxel");
    refused(with_float(compact_at, -5.0f), "negative count of passes");
    refused(with_float(compact_at + 2 * sizeof(float), std::nanf("")), "is not finite");
    refused(with_float(compact_at + 4 * sizeof(float), -1.0f), "negative sum of squares");
    refused(with_float(compact_at + 6 * sizeof(float), 1.5f), "has line 0 = 1.5, outside its range");
    {
        // Sums in range one by one whose log-masses overflow together (tilt1 and odds1 near FLT_MAX): no
        // belief, however its statistics come out.
        SectionFile g = f;
        const float huge = 3.0e38f;
        for (const std::size_t field : {std::size_t(1), std::size_t(3)})
            g.chunks[k].raw.replace(compact_at + field * sizeof(float), sizeof huge, reinterpret_cast<const char*>(&huge), sizeof huge);
        refused(put_together(g), "sums to");
    }
    {
        SectionFile g = f;  // a voxel tagged as the wrong kind, or as none
        g.chunks[k].raw[first_compact] = char(0);
        refused(put_together(g), "histograms, not");
        g.chunks[k].raw[first_compact] = char(7);
        refused(put_together(g), "has record tag 7");
        g = f;  // two histograms swapped: each disagrees with the statistics saved for its voxel
        std::string& raw = g.chunks[k].raw;
        const std::size_t record = 50 * sizeof(float);
        std::size_t other = 1;
        while (raw.compare(histogram_at, record, raw, histogram_at + other * record, record) == 0) ++other;
        ASSERT_LT(other, mixed.histograms);
        const std::string first = raw.substr(histogram_at, record);
        raw.replace(histogram_at, record, raw, histogram_at + other * record, record);
        raw.replace(histogram_at + other * record, record, first);
        refused(put_together(g), "disagree with its belief");
        g = f;  // two compact records swapped: their statistics, taken eight at a time, are not those saved
        std::string& records = g.chunks[k].raw;
        const std::size_t compact = sizeof(crm_compact), compacts = mixed.voxels - mixed.histograms;
        // A partner that differs in a field the belief depends on (all but odds3, the bound's alone).
        auto same_belief = [&](std::size_t other) {
            const std::size_t odds3 = offsetof(crm_compact, odds3), at = compact_at + other * compact;
            return records.compare(compact_at, odds3, records, at, odds3) == 0 &&
                   records.compare(compact_at + odds3 + sizeof(float), compact - odds3 - sizeof(float), records,
                                   at + odds3 + sizeof(float), compact - odds3 - sizeof(float)) == 0;
        };
        std::size_t second = 1;
        while (second < compacts && same_belief(second)) ++second;
        ASSERT_LT(second, compacts);
        const std::string one = records.substr(compact_at, compact);
        records.replace(compact_at, compact, records, compact_at + second * compact, compact);
        records.replace(compact_at + second * compact, compact, one);
        refused(put_together(g), "disagree with its belief");
    }
    {
        SectionFile g = f;  // more voxels than the map's occupancy_mean
        g.header[8] = char(g.header[8] + 1);
        refused(put_together(g), "voxels, occupancy_mean");
        g = f;  // records of another storage
        g.header[20] = char(51);
        refused(put_together(g), "are not those of the map's options");
        g = f;  // chunks of no voxels, or of more than a chunk may hold
        for (std::uint32_t v : {0u, 1u << 17}) {
            for (int i = 0; i < 4; ++i) g.header[28 + std::size_t(i)] = char((v >> (8 * i)) & 0xFF);
            refused(put_together(g), "belief section chunks of " + std::to_string(v) + " voxels");
        }
    }
    // Counts that would make a reader allocate or read what is not there, and frames that are not
    // exactly the records the counts say.
    using Edit = std::function<void(std::size_t, std::uint32_t*, std::string&)>;
    auto first_chunk = [](const std::function<void(std::uint32_t*, std::string&)>& edit) -> Edit {
        return [edit](std::size_t i, std::uint32_t* c, std::string& frame) {
            if (i == 0) edit(c, frame);
        };
    };
    refused(put_together(f, first_chunk([](std::uint32_t* c, std::string&) { c[0] = 0xFFFFFFFFu; })), "claims 4294967295 voxels");
    refused(put_together(f, first_chunk([](std::uint32_t* c, std::string&) { c[0] = 0; })), "claims 0 voxels");
    refused(put_together(f, first_chunk([](std::uint32_t* c, std::string&) { c[1] = c[0] + 1; })), "with a histogram");
    refused(put_together(f, first_chunk([](std::uint32_t* c, std::string&) { c[2] = 0xFFFFFFFFu; })), "claims 4294967295 compressed bytes");
    refused(put_together(f, first_chunk([](std::uint32_t* c, std::string& frame) {
                frame += "extra bytes after the frame";
                c[2] = std::uint32_t(frame.size());
            })),
            "does not hold the records it claims");
    {
        SectionFile g = f;  // records that do not add up to the counts
        g.chunks[k].raw.push_back('\0');
        refused(put_together(g), "does not hold the records it claims");
        g = f;  // a chunk lost, or one too many
        g.chunks.pop_back();
        refused(put_together(g), "the belief section ends after");
        g = f;
        g.chunks.push_back(f.chunks.back());
        refused(put_together(g), "does not end after its voxels");
    }
    refused(put_together(f, nullptr, 4), "does not point at a belief section");
    {
        // A log8 record whose scale byte names no scale; a compact record in a map without the tier.
        MapOptions o;
        o.storage = crmap::BeliefStorage::Log8;
        Map log8(o);
        std::vector<float> belief(std::size_t(log8.levels()), 1.0f);
        log8.set_belief({{1, 2, 3}, {4, 5, 6}}, belief.data());
        log8.save(bad);
        SectionFile g = take_apart(read_bytes(bad));
        ASSERT_EQ(g.chunks.size(), 1u);
        g.chunks[0].raw[8] = char(200);  // the first record's scale byte, after the padded tags
        refused(put_together(g), "has scale 200");
        o.storage = crmap::BeliefStorage::Float32;
        o.compact_tolerance = 0.0;
        Map exact(o);
        exact.set_belief({{1, 2, 3}, {4, 5, 6}}, belief.data());
        exact.save(bad);
        g = take_apart(read_bytes(bad));
        g.chunks[0].histograms = 1;
        g.chunks[0].raw[1] = char(1);
        refused(put_together(g), "1 with a histogram");
    }
    // And nothing was left half-read: the good file still loads.
    EXPECT_TRUE(crmap_test::snapshot(Map::load(good)) == crmap_test::snapshot(map));
}

TEST(MapFile, ForeignVdbFilesAreRejected) {
    const std::string dir = crmap_test::temp_dir("foreign");
    openvdb::initialize();
    auto grid = openvdb::FloatGrid::create(0.0f);
    grid->setName("density");
    grid->tree().setValue(openvdb::Coord(1, 2, 3), 1.0f);
    const std::string path = dir + "/foreign.vdb";
    openvdb::io::File(path).write({grid});
    try {
        Map::load(path);
        ADD_FAILURE() << "foreign file accepted";
    } catch (const FormatError& e) {
        EXPECT_NE(std::string(e.what()).find("trailer"), std::string::npos) << e.what();
    }
}

TEST(MapFile, SaveIntoAMissingDirectoryFailsCleanly) {
    const Map map = mapped_room(7);
    EXPECT_THROW(map.save("/nonexistent-dir/x/map.vdb"), IoError);
}

TEST(MapFile, LoadsWhileAnotherProcessSavesOverTheFile) {
    // A child process saves two different maps over one path in turn (each save renames a whole file
    // over it) while this one loads it: every load reads one whole file, the one whose checksum it
    // verified, and returns one of the two maps.
    const std::string dir = crmap_test::temp_dir("reload");
    const std::string path = dir + "/map.vdb";
    const Map small = mapped_room(7), large = mapped_room(50);
    small.save(path);
    const auto small_snap = crmap_test::snapshot(small), large_snap = crmap_test::snapshot(large);
    const pid_t child = ::fork();
    ASSERT_GE(child, 0);
    if (child == 0) {
        for (;;) {
            large.save(path);
            small.save(path);
        }
    }
    int loads = 0, failures = 0;
    std::string first_failure;
    for (; loads < 40; ++loads) {
        try {
            const auto snap = crmap_test::snapshot(Map::load(path));
            if (!(snap == small_snap || snap == large_snap)) ++failures, first_failure = "a map that was never saved";
        } catch (const crmap::Error& e) {
            if (failures++ == 0) first_failure = e.what();
        }
    }
    ::kill(child, SIGKILL);
    int status = 0;
    ::waitpid(child, &status, 0);
    EXPECT_EQ(failures, 0) << "of " << loads << " loads; the first: " << first_failure;
}

TEST(MapFile, KillDuringSaveLeavesAWholeMap) {
    // A child process saves over the file in a loop and is killed with SIGKILL while a temporary file
    // is being written; the file must then hold a whole map, the old one or a complete new one.
    const std::string dir = crmap_test::temp_dir("kill");
    const std::string path = dir + "/map.vdb";
    const Map old_map = mapped_room(7);
    old_map.save(path);
    const Map new_map = mapped_room(50);
    const auto old_snap = crmap_test::snapshot(old_map), new_snap = crmap_test::snapshot(new_map);
    const pid_t child = ::fork();
    ASSERT_GE(child, 0);
    if (child == 0) {
        for (;;) new_map.save(path);
    }
    bool killed_mid_write = false;
    for (int waited_ms = 0; waited_ms < 20000 && !killed_mid_write; ++waited_ms) {
        if (files_in(dir) > 1) {  // a temporary file exists: the child is writing
            ::usleep(2000);
            ::kill(child, SIGKILL);
            killed_mid_write = files_in(dir) > 1;
            break;
        }
        ::usleep(1000);
    }
    ::kill(child, SIGKILL);
    int status = 0;
    ::waitpid(child, &status, 0);
    EXPECT_TRUE(killed_mid_write) << "the child was not caught writing";
    const auto snap = crmap_test::snapshot(Map::load(path));
    EXPECT_TRUE(snap == old_snap || snap == new_snap);
    // The killed child's temporary is cleaned up by the next save to the same path.
    if (killed_mid_write) {
        EXPECT_GT(files_in(dir), 1);
        old_map.save(path);
        EXPECT_EQ(files_in(dir), 1);
    }
}

}  // namespace

// The planner state's wait for evidence applies to the call the prior itself would make. Under the
// default small-mean prior a wall voxel's σ rises above the prior's as its mean rises, and such a voxel
// must still be called occupied; a voxel barely touched stays unknown rather than free.
TEST(State, OnlyThePriorsOwnCallWaitsForTheBeliefToNarrow) {
    Map m{MapOptions{}};
    crmap::Integrator integ(m);
    crmap::sensors::LidarModel lidar;
    lidar.sigma_m = 0.02;
    std::vector<double> wall;
    for (int i = 0; i < 3; ++i) wall.insert(wall.end(), {2.0, 0.01 * i, 0.0});
    crmap::sensors::integrate_points(integ, PointSpan(wall.data(), 3), {0, 0, 0}, lidar);
    const double probe[] = {2.0, 0.0, 0.0, 1.0, 0.0, 0.0};
    float sd[2];
    VoxelState st[2];
    m.std(PointSpan(probe, 2), sd);
    m.state(PointSpan(probe, 2), st);
    EXPECT_GT(sd[0], 0.9f * m.prior_std());  // wider than the prior ...
    EXPECT_EQ(st[0], VoxelState::Occupied);  // ... and against the prior's call: occupied
    EXPECT_EQ(st[1], VoxelState::Free);      // three passes narrowed the free voxel below 0.9 σ_prior

    // A voxel the prior calls free, whose belief has not narrowed yet: unknown.
    crmap::StateThresholds strict;
    strict.unknown_std_fraction = 0.01;
    m.state(PointSpan(probe + 3, 1), st, strict);
    EXPECT_EQ(st[0], VoxelState::Unknown);

    // The level is a threshold like the others: saved and loaded with the map.
    MapOptions o;
    o.state.occupied_level = 0.2;
    Map with_level(o);
    const std::string path = crmap_test::temp_dir("level") + "/level.vdb";
    with_level.save(path);
    EXPECT_EQ(Map::load(path).options().state.occupied_level, 0.2);
    o.state.occupied_level = 1.0;
    EXPECT_THROW(Map{o}, ConfigError);
}
