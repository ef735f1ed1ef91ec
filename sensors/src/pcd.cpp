#include "crmap/sensors/pcd.h"

#include <algorithm>
#include <cstdint>
#include <cstring>

#include "crmap/errors.h"
#include "crmap/sensors/parse.h"
#include "text_parse.h"

namespace crmap {
namespace sensors {

namespace {

struct Field {
    std::string name;
    std::size_t size = 4;
    char type = 'F';
    std::size_t count = 1;
    std::size_t offset = 0;
};

float read_float_field(const char* p, std::size_t size) {
    if (size == 4) {
        float f;
        std::memcpy(&f, p, 4);
        return f;
    }
    double d;
    std::memcpy(&d, p, 8);
    return static_cast<float>(d);
}

// LZF decompression (liblzf's format, which PCL uses): a control byte below 32 starts a run of
// ctrl + 1 literal bytes; otherwise it is a back reference of length (ctrl >> 5) + 2 (a length field
// of 7 continues in the next byte) at distance ((ctrl & 31) << 8 | next byte) + 1.
std::string lzf_decompress(const char* in, std::size_t in_size, std::size_t out_size, const std::string& path,
                           std::size_t file_offset) {
    std::string out;
    out.reserve(out_size);
    std::size_t i = 0;
    auto fail = [&](const char* what) {
        throw FormatError(path + ": byte " + std::to_string(file_offset + i) + ": corrupt LZF data (" + what + ")");
    };
    while (i < in_size) {
        const unsigned ctrl = static_cast<unsigned char>(in[i++]);
        if (ctrl < 32) {
            const std::size_t run = ctrl + 1;
            if (i + run > in_size || out.size() + run > out_size) fail("literal run past the end");
            out.append(in + i, run);
            i += run;
            continue;
        }
        std::size_t len = ctrl >> 5;
        if (len == 7) {
            if (i >= in_size) fail("missing length byte");
            len += static_cast<unsigned char>(in[i++]);
        }
        len += 2;
        if (i >= in_size) fail("missing offset byte");
        const std::size_t back = ((std::size_t(ctrl & 31) << 8) | static_cast<unsigned char>(in[i++])) + 1;
        if (back > out.size() || out.size() + len > out_size) fail("reference outside the data");
        const std::size_t from = out.size() - back;
        for (std::size_t k = 0; k < len; ++k) out.push_back(out[from + k]);
    }
    if (out.size() != out_size) fail("decompressed size differs from the header");
    return out;
}

// The point data after a PCD header, for each DATA kind: `pos` is where it starts, `record` the bytes of one
// point (binary), `data_bytes` what points × record must fill, xyz the x, y and z fields.
struct PcdData {
    const std::string& bytes;
    const std::string& name;
    std::size_t pos = 0, line_no = 0;
    std::uint64_t points = 0, data_bytes = 0;
    std::size_t record = 0;
    const std::vector<Field>& fields;
    const Field* xyz[3] = {nullptr, nullptr, nullptr};
};

PointCloudXYZ read_pcd_compressed(const PcdData& d, const InflateLimits& limits) {
    PointCloudXYZ cloud;
    // PCL's layout: uint32 compressed size, uint32 raw size, LZF data; the raw data holds each field
    // for all points in turn (x of every point, then y, ...).
    if (d.bytes.size() - d.pos < 8) throw FormatError(d.name + ": byte " + std::to_string(d.pos) + ": truncated compressed header");
    std::uint32_t packed = 0, raw = 0;
    std::memcpy(&packed, d.bytes.data() + d.pos, 4);
    std::memcpy(&raw, d.bytes.data() + d.pos + 4, 4);
    if (std::uint64_t(raw) != d.data_bytes)
        throw FormatError(d.name + ": byte " + std::to_string(d.pos + 4) + ": raw size " + std::to_string(raw) + " differs from " +
                          std::to_string(d.points) + " points of " + std::to_string(d.record) + " bytes");
    if (d.bytes.size() - d.pos - 8 < packed)
        throw FormatError(d.name + ": byte " + std::to_string(d.pos + 8) + ": compressed data truncated: the header claims " +
                          std::to_string(packed) + " bytes, the file has " + std::to_string(d.bytes.size() - d.pos - 8));
    // LZF expands at most 88× (a 3-byte back reference copies 264 bytes); the allowance is tighter.
    const std::uint64_t allowed = limits.allowance(packed);
    if (raw > allowed)
        throw CapacityError(d.name + ": byte " + std::to_string(d.pos + 4) + ": " + std::to_string(packed) +
                            " bytes of LZF data claim to inflate to " + std::to_string(raw) + " bytes, more than the " +
                            std::to_string(allowed) + " allowed (InflateLimits: " + std::to_string(limits.max_ratio) +
                            "x the compressed size, at least " + std::to_string(limits.min_allowance_bytes) + ")");
    const std::string soa = lzf_decompress(d.bytes.data() + d.pos + 8, packed, raw, d.name, d.pos + 8);
    cloud.xyz.resize(std::size_t(d.points) * 3);
    for (int a = 0; a < 3; ++a) {
        const std::size_t base = std::size_t(d.points) * d.xyz[a]->offset;  // field blocks follow each other
        for (std::size_t n = 0; n < d.points; ++n)
            cloud.xyz[3 * n + std::size_t(a)] = read_float_field(soa.data() + base + n * d.xyz[a]->size, d.xyz[a]->size);
    }
    return cloud;
}

PointCloudXYZ read_pcd_binary(const PcdData& d) {
    PointCloudXYZ cloud;
    const std::uint64_t need = d.data_bytes;
    if (d.bytes.size() - d.pos < need)
        throw FormatError(d.name + ": binary point data at byte offset " + std::to_string(d.pos) + " is truncated: " +
                          std::to_string(d.points) + " points of " + std::to_string(d.record) + " bytes need " +
                          std::to_string(need) + " bytes, the file has " + std::to_string(d.bytes.size() - d.pos));
    cloud.xyz.resize(std::size_t(d.points) * 3);
    const char* base = d.bytes.data() + d.pos;
    for (std::size_t n = 0; n < d.points; ++n)
        for (int a = 0; a < 3; ++a)
            cloud.xyz[3 * n + std::size_t(a)] = read_float_field(base + n * d.record + d.xyz[a]->offset, d.xyz[a]->size);
    return cloud;
}

PointCloudXYZ read_pcd_ascii(const PcdData& d) {
    std::size_t pos = d.pos, line_no = d.line_no;  // advanced line by line below
    PointCloudXYZ cloud;
    std::size_t tokens_per_point = 0;
    std::size_t token_index[3] = {0, 0, 0};
    for (const Field& f : d.fields) {
        for (int a = 0; a < 3; ++a)
            if (&f == d.xyz[a]) token_index[a] = tokens_per_point;
        tokens_per_point += f.count;
    }
    if (d.points > d.bytes.size())
        detail::fail_line(d.name, line_no, "POINTS " + std::to_string(d.points) + " exceeds what the " + std::to_string(d.bytes.size()) +
                                     " bytes of the file can hold");
    // Every point takes at least one byte per value and a separator after it (but the last): reserve
    // no more than the data can hold; a shorter file ends in the loop, with the line it ends at.
    cloud.xyz.reserve(std::size_t(std::min<std::uint64_t>(d.points, (d.bytes.size() - pos + 1) / (2 * tokens_per_point))) * 3);
    std::size_t got = 0;
    while (got < d.points) {
        if (pos >= d.bytes.size())
            detail::fail_line(d.name, line_no + 1, "end of file after " + std::to_string(got) + " of " + std::to_string(d.points) + " points");
        const std::size_t eol = d.bytes.find('\n', pos);
        const std::string line = d.bytes.substr(pos, (eol == std::string::npos ? d.bytes.size() : eol) - pos);
        pos = eol == std::string::npos ? d.bytes.size() : eol + 1;
        ++line_no;
        const auto tok = detail::split_ws(line);
        if (tok.empty()) continue;
        if (tok.size() != tokens_per_point)
            detail::fail_line(d.name, line_no, "expected " + std::to_string(tokens_per_point) + " values, found " + std::to_string(tok.size()));
        for (int a = 0; a < 3; ++a) {
            double v;
            if (!detail::parse_double(tok[token_index[a]], &v))
                detail::fail_line(d.name, line_no, "'" + detail::quoted_text(tok[token_index[a]]) + "' is not a number");
            cloud.xyz.push_back(static_cast<float>(v));
        }
        ++got;
    }
    return cloud;
}

}  // namespace

PointCloudXYZ parse_pcd(const std::string& bytes, const std::string& name, const InflateLimits& limits) {

    std::vector<Field> fields;
    unsigned long long width = 0, height = 1, points = 0;
    bool have_points = false, have_width = false;
    std::string data_kind;
    std::size_t pos = 0, line_no = 0;
    std::vector<std::string> sizes, types, counts;
    std::size_t sizes_line = 0, types_line = 0, counts_line = 0;
    while (data_kind.empty()) {
        if (pos >= bytes.size()) detail::fail_line(name, line_no + 1, "end of file before the DATA line");
        const std::size_t eol = bytes.find('\n', pos);
        const std::string line = bytes.substr(pos, (eol == std::string::npos ? bytes.size() : eol) - pos);
        pos = eol == std::string::npos ? bytes.size() : eol + 1;
        ++line_no;
        const auto tok = detail::split_ws(line);
        if (tok.empty() || tok[0][0] == '#') continue;
        const std::string& key = tok[0];
        if (key == "VERSION" || key == "VIEWPOINT") continue;
        if (key == "FIELDS") {
            for (std::size_t i = 1; i < tok.size(); ++i) fields.push_back(Field{tok[i]});
            if (fields.empty()) detail::fail_line(name, line_no, "FIELDS lists no field");
        } else if (key == "SIZE") {
            sizes.assign(tok.begin() + 1, tok.end());
            sizes_line = line_no;
        } else if (key == "TYPE") {
            types.assign(tok.begin() + 1, tok.end());
            types_line = line_no;
        } else if (key == "COUNT") {
            counts.assign(tok.begin() + 1, tok.end());
            counts_line = line_no;
        } else if (key == "WIDTH" || key == "HEIGHT" || key == "POINTS") {
            unsigned long long v = 0;
            if (tok.size() != 2 || !detail::parse_count(tok[1], 1ull << 40, &v))
                detail::fail_line(name, line_no, key + " needs one non-negative integer");
            if (key == "WIDTH") {
                width = v;
                have_width = true;
            } else if (key == "HEIGHT") {
                height = v;
            } else {
                points = v;
                have_points = true;
            }
        } else if (key == "DATA") {
            if (tok.size() != 2) detail::fail_line(name, line_no, "DATA needs one of ascii, binary");
            data_kind = tok[1];
            if (data_kind != "ascii" && data_kind != "binary" && data_kind != "binary_compressed")
                detail::fail_line(name, line_no, "unknown DATA kind '" + detail::quoted_text(data_kind) + "' (expected ascii, binary or binary_compressed)");
        } else {
            detail::fail_line(name, line_no, "unknown header key '" + detail::quoted_text(key) + "'");
        }
    }
    if (fields.empty()) detail::fail_line(name, line_no, "no FIELDS line before DATA");
    if (sizes.size() != fields.size()) detail::fail_line(name, sizes_line ? sizes_line : line_no, "SIZE must list one size per field");
    if (types.size() != fields.size()) detail::fail_line(name, types_line ? types_line : line_no, "TYPE must list one type per field");
    if (!counts.empty() && counts.size() != fields.size()) detail::fail_line(name, counts_line, "COUNT must list one count per field");
    std::size_t record = 0;
    for (std::size_t i = 0; i < fields.size(); ++i) {
        unsigned long long size = 0, count = 1;
        if (!detail::parse_count(sizes[i], 8, &size) || (size != 1 && size != 2 && size != 4 && size != 8))
            detail::fail_line(name, sizes_line, "field '" + detail::quoted_text(fields[i].name) + "' has invalid SIZE '" + detail::quoted_text(sizes[i]) + "'");
        if (types[i].size() != 1 || std::strchr("FIU", types[i][0]) == nullptr)
            detail::fail_line(name, types_line, "field '" + detail::quoted_text(fields[i].name) + "' has invalid TYPE '" + detail::quoted_text(types[i]) + "'");
        if (!counts.empty() && (!detail::parse_count(counts[i], 1u << 20, &count) || count == 0))
            detail::fail_line(name, counts_line, "field '" + detail::quoted_text(fields[i].name) + "' has invalid COUNT '" + detail::quoted_text(counts[i]) + "'");
        fields[i].size = std::size_t(size);
        fields[i].type = types[i][0];
        fields[i].count = std::size_t(count);
        fields[i].offset = record;
        record += fields[i].size * fields[i].count;  // ≤ 8 × 2^20 per field: no overflow for any line length
    }
    const Field* xyz[3] = {nullptr, nullptr, nullptr};
    for (const Field& f : fields)
        for (int a = 0; a < 3; ++a)
            if (f.name == std::string(1, char('x' + a))) xyz[a] = &f;
    for (int a = 0; a < 3; ++a) {
        const std::string axis(1, char('x' + a));
        if (!xyz[a]) detail::fail_line(name, line_no, "no '" + axis + "' field");
        if (xyz[a]->type != 'F' || (xyz[a]->size != 4 && xyz[a]->size != 8) || xyz[a]->count != 1)
            detail::fail_line(name, line_no, "field '" + axis + "' must be TYPE F, SIZE 4 or 8, COUNT 1");
    }
    // WIDTH, HEIGHT and POINTS are each at most 2^40, so their products are checked, never wrapped.
    std::uint64_t grid = 0;
    if (have_width && !detail::mul_u64(width, height, &grid))
        detail::fail_line(name, line_no, "WIDTH " + std::to_string(width) + " x HEIGHT " + std::to_string(height) + " overflows 64 bits");
    if (!have_points) points = grid;
    if (have_width && points != grid)
        detail::fail_line(name, line_no, "POINTS " + std::to_string(points) + " differs from WIDTH x HEIGHT = " + std::to_string(grid));
    std::uint64_t data_bytes = 0;  // what the binary kinds' point data must hold
    if (!detail::mul_u64(points, record, &data_bytes))
        detail::fail_line(name, line_no, std::to_string(points) + " points of " + std::to_string(record) + " bytes overflow 64 bits");

    PcdData d{bytes, name, pos, line_no, points, data_bytes, record, fields, {xyz[0], xyz[1], xyz[2]}};
    if (data_kind == "binary_compressed") return read_pcd_compressed(d, limits);
    if (data_kind == "binary") return read_pcd_binary(d);
    return read_pcd_ascii(d);  // one point per line, one token per field element
}

PointCloudXYZ read_pcd(const std::string& path, const InflateLimits& limits) {
    return parse_pcd(detail::read_whole_file(path), path, limits);
}

}  // namespace sensors
}  // namespace crmap
