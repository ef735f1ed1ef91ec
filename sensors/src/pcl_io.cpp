// Map exports (PLY, PCD) and PLY reading through PCL's pcl::io, and the viridis colour map. Without PCL
// (CRMAP_HAVE_PCL 0) the colour map and the option names still work and the file functions throw
// BackendError, as the OctoMap functions do without OctoMap.
#include "crmap/sensors/export.h"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "crmap/errors.h"
#include "crmap/files.h"
#include "crmap/sensors/datasets.h"

#if CRMAP_HAVE_PCL
#include <pcl/console/print.h>
#include <pcl/conversions.h>
#include <pcl/io/pcd_io.h>
#include <pcl/io/ply_io.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstring>
#include <exception>

#include "crmap/sensors/pcl.h"
#include "text_parse.h"
#endif

namespace crmap {
namespace sensors {

std::string to_string(ExportVoxels voxels) { return voxels == ExportVoxels::Known ? "known" : "all"; }
std::string to_string(ExportColor color) { return color == ExportColor::Std ? "std" : "mean"; }

ExportVoxels export_voxels_from_string(const std::string& name, const std::string& what) {
    if (name == "all") return ExportVoxels::All;
    if (name == "known") return ExportVoxels::Known;
    throw ConfigError(what + ": expected all or known, got '" + name + "'");
}

ExportColor export_color_from_string(const std::string& name, const std::string& what) {
    if (name == "mean") return ExportColor::Mean;
    if (name == "std") return ExportColor::Std;
    throw ConfigError(what + ": expected mean or std, got '" + name + "'");
}

namespace {

// matplotlib's viridis (van der Walt and Smith, 2015) at t = i / 16, i = 0..16, sampled from its
// 256-entry table. Linear interpolation between these stays within 6/255 of the full table.
constexpr float kViridis[17][3] = {
    {0.2670f, 0.0049f, 0.3294f}, {0.2823f, 0.0950f, 0.4173f}, {0.2788f, 0.1755f, 0.4834f}, {0.2590f, 0.2515f, 0.5247f},
    {0.2297f, 0.3224f, 0.5457f}, {0.1994f, 0.3876f, 0.5546f}, {0.1727f, 0.4488f, 0.5579f}, {0.1490f, 0.5081f, 0.5573f},
    {0.1276f, 0.5669f, 0.5506f}, {0.1206f, 0.6258f, 0.5335f}, {0.1579f, 0.6838f, 0.5017f}, {0.2461f, 0.7389f, 0.4520f},
    {0.3692f, 0.7889f, 0.3829f}, {0.5160f, 0.8312f, 0.2943f}, {0.6785f, 0.8637f, 0.1895f}, {0.8456f, 0.8873f, 0.0997f},
    {0.9932f, 0.9062f, 0.1439f},
};

}  // namespace

std::array<std::uint8_t, 3> viridis_rgb(double t) {
    if (!(t > 0.0)) t = 0.0;  // NaN too
    if (t > 1.0) t = 1.0;
    const double x = t * 16.0;
    const int i = std::min(15, int(x));
    const double f = x - double(i);
    std::array<std::uint8_t, 3> rgb{};
    for (int c = 0; c < 3; ++c) {
        const double v = (1.0 - f) * double(kViridis[i][c]) + f * double(kViridis[i + 1][c]);
        rgb[std::size_t(c)] = std::uint8_t(std::lround(std::clamp(v, 0.0, 1.0) * 255.0));
    }
    return rgb;
}

double export_color_position(ExportColor color, float mean, float std, float prior_std) {
    double t = 0.0;
    if (color == ExportColor::Mean)
        t = double(mean);
    else if (prior_std > 0.0f)
        t = double(std) / double(prior_std);
    if (!(t > 0.0)) return 0.0;
    return std::min(t, 1.0);
}

#if CRMAP_HAVE_PCL

bool have_pcl() { return true; }

namespace {

// PCL reports its errors on stderr (pcl::console); the library never prints, so PCL is silenced while
// crmap calls it and every failure becomes a typed error instead. The level is process-wide: restored
// on the way out.
class QuietPcl {
public:
    QuietPcl() : saved_(pcl::console::getVerbosityLevel()) { pcl::console::setVerbosityLevel(pcl::console::L_ALWAYS); }
    ~QuietPcl() { pcl::console::setVerbosityLevel(saved_); }
    QuietPcl(const QuietPcl&) = delete;
    QuietPcl& operator=(const QuietPcl&) = delete;

private:
    pcl::console::VERBOSITY_LEVEL saved_;
};

// Runs write(tmp) (a PCL writer returning < 0 or throwing on failure), checks what it wrote with
// points_in(tmp) (our own reader of the format: PCL's writers do not see a stream's errors, so a full
// disk left a truncated file they reported written), flushes it to the disk, then renames tmp over path.
template <class Write, class Count>
void write_atomic(const std::string& path, const char* what, std::size_t points, Write write, Count points_in) {
    const std::string tmp = temporary_beside(path);
    try {
        QuietPcl quiet;
        if (write(tmp) < 0) throw IoError(std::string(what) + " " + path + ": cannot write " + tmp);
        std::size_t read_back = 0;
        try {
            read_back = points_in(tmp);
        } catch (const FormatError& e) {
            throw IoError(std::string(what) + " " + path + ": " + tmp + " was not written whole (a full disk?): " + e.what());
        }
        if (read_back != points)
            throw IoError(std::string(what) + " " + path + ": " + tmp + " holds " + std::to_string(read_back) + " of the " +
                          std::to_string(points) + " points written (a full disk?)");
        sync_file(tmp, what);
    } catch (const Error&) {
        std::remove(tmp.c_str());
        throw;
    } catch (const std::exception& e) {  // pcl::IOException, std::bad_alloc
        std::remove(tmp.c_str());
        std::string why = e.what();
        while (!why.empty() && (why[0] == ':' || why[0] == ' ')) why.erase(0, 1);  // PCL's messages begin with ": "
        throw IoError(std::string(what) + " " + path + ": cannot write " + tmp + ": " + why);
    }
    if (std::rename(tmp.c_str(), path.c_str()) != 0) {
        const std::string reason = std::strerror(errno);
        std::remove(tmp.c_str());
        throw IoError(std::string(what) + " " + path + ": cannot rename " + tmp + " over it: " + reason);
    }
}

// A PLY property's type size in bytes; 0 for an unknown type.
std::uint64_t ply_type_size(const std::string& t) {
    if (t == "char" || t == "uchar" || t == "int8" || t == "uint8") return 1;
    if (t == "short" || t == "ushort" || t == "int16" || t == "uint16") return 2;
    if (t == "int" || t == "uint" || t == "int32" || t == "uint32" || t == "float" || t == "float32") return 4;
    if (t == "double" || t == "float64") return 8;
    return 0;
}

// What a PLY header claims, as read line by line (read_ply_header).
struct PlyHeader {
    struct Element {
        std::string name;
        std::uint64_t count = 0, min_bytes = 0;  // records, and the least bytes one of them takes
        std::size_t line = 0;
    };
    std::vector<Element> elements;
    bool have_vertex = false, xyz[3] = {false, false, false};
    std::vector<std::pair<std::string, std::string>> vertex_props;  // (type, name) in order
    std::size_t vertex_line = 0, end_line = 0, data_offset = 0;
    // PCL's reader takes its cloud's width and height from "obj_info num_cols / num_rows".
    unsigned long long cols = 0, rows = 0;
    bool have_cols = false, have_rows = false;
    std::size_t organised_line = 0;
    bool ascii = false;
};

// One "property" line of the current element: the least bytes it adds to a record (binary: its size,
// one count per list; ascii: two characters, a value and a separator), and the vertex's x y z and order.
void read_ply_property(const std::vector<std::string>& tok, bool ascii, bool in_vertex, std::size_t line_no,
                       const std::string& path, PlyHeader& h) {
    if (h.elements.empty()) detail::fail_line(path, line_no, "property before any element");
    std::uint64_t least = 0;
    if (tok.size() == 5 && tok[1] == "list") {
        // PCL sizes every vertex record by the first vertex's list, so one list could claim any size.
        if (in_vertex) detail::fail_line(path, line_no, "a list property in the vertex element is not supported");
        least = ascii ? 2 : ply_type_size(tok[2]);
        if (ply_type_size(tok[2]) == 0 || ply_type_size(tok[3]) == 0) detail::fail_line(path, line_no, "unknown list property types");
    } else if (tok.size() == 3 && ply_type_size(tok[1]) != 0) {
        least = ascii ? 2 : ply_type_size(tok[1]);
        if (in_vertex) {
            h.vertex_props.emplace_back(tok[1], tok[2]);
            h.vertex_line = line_no;
            for (int a = 0; a < 3; ++a)
                if (tok[2] == std::string(1, char('x' + a))) h.xyz[a] = true;
        }
    } else {
        detail::fail_line(path, line_no, "property needs a known type and a name (or list, two types and a name)");
    }
    h.elements.back().min_bytes += least;
}

PlyHeader read_ply_header(const std::string& bytes, const std::string& path) {
    PlyHeader h;
    std::size_t pos = 0, line_no = 0;
    bool ascii = false, have_format = false, in_vertex = false;
    for (;;) {
        if (pos >= bytes.size()) detail::fail_line(path, line_no + 1, "end of file before end_header");
        const std::size_t eol = bytes.find('\n', pos);
        std::string line = bytes.substr(pos, (eol == std::string::npos ? bytes.size() : eol) - pos);
        pos = eol == std::string::npos ? bytes.size() : eol + 1;
        ++line_no;
        if (!line.empty() && line.back() == '\r') line.pop_back();
        // PCL finds a line's keyword past leading blanks but then splits the whole line for obj_info,
        // whose first token is then empty: it aborts on an assert (a fuzz find). So every header line
        // begins with its keyword.
        if (!line.empty() && (line[0] == ' ' || line[0] == '\t')) detail::fail_line(path, line_no, "a header line begins with blanks");
        const auto tok = detail::split_ws(line);
        if (line_no == 1) {
            if (tok.size() != 1 || tok[0] != "ply") detail::fail_line(path, 1, "not a PLY file (the first line is not 'ply')");
            continue;
        }
        if (tok.size() >= 2 && tok[0] == "obj_info" && (tok[1] == "num_cols" || tok[1] == "num_rows")) {
            unsigned long long v = 0;
            if (tok.size() != 3 || !detail::parse_count(tok[2], ~0ull, &v)) detail::fail_line(path, line_no, "obj_info " + tok[1] + " needs a count");
            (tok[1] == "num_cols" ? h.cols : h.rows) = v;
            (tok[1] == "num_cols" ? h.have_cols : h.have_rows) = true;
            h.organised_line = line_no;
            continue;
        }
        if (tok.empty() || tok[0] == "comment" || tok[0] == "obj_info") continue;
        if (tok[0] == "end_header") break;
        if (tok[0] == "format") {
            if (tok.size() != 3 || (tok[1] != "ascii" && tok[1] != "binary_little_endian" && tok[1] != "binary_big_endian"))
                detail::fail_line(path, line_no, "format must be ascii, binary_little_endian or binary_big_endian and a version");
            ascii = tok[1] == "ascii";
            h.ascii = ascii;
            have_format = true;
        } else if (tok[0] == "element") {
            unsigned long long n = 0;
            if (tok.size() != 3 || !detail::parse_count(tok[2], ~0ull, &n)) detail::fail_line(path, line_no, "element needs a name and a count");
            h.elements.push_back({tok[1], n, 0, line_no});
            in_vertex = tok[1] == "vertex";
            h.have_vertex = h.have_vertex || in_vertex;
        } else if (tok[0] == "property") {
            read_ply_property(tok, ascii, in_vertex, line_no, path, h);
        } else {
            detail::fail_line(path, line_no, "unknown header keyword '" + detail::quoted_text(tok[0]) + "'");
        }
    }
    if (!have_format) detail::fail_line(path, line_no, "no format line before end_header");
    h.end_line = line_no;
    h.data_offset = pos;
    return h;
}

// PCL packs the vertex colours into one 4-byte rgb field, and only colours of type uchar (uint8): red
// adds the field and marks where it goes, blue writes it, green only waits for blue, alpha amends it (a
// char red or a float green is an ordinary property to PCL). So its record's size and the offsets it
// writes at agree only when its colours come whole: red, green, blue (and alpha), in that order. Anything
// else writes past its records (a char red before uchar green and blue, or green and blue without red
// before a float, aborted on its asserts: fuzz finds) or shifts the properties after them (red alone
// leaves x y z after it in the wrong places; as the last property it shifts nothing).
void check_ply_colours(const PlyHeader& h, const std::string& path) {
    for (const char* prefix : {"", "diffuse_"}) {
        const std::string p(prefix);
        const char* names[4] = {"red", "green", "blue", "alpha"};  // PCL amends for "alpha" only, unprefixed
        const int kinds = p.empty() ? 4 : 3;
        long at[4] = {-1, -1, -1, -1};
        bool twice = false, any = false;
        for (std::size_t i = 0; i < h.vertex_props.size(); ++i) {
            const std::string& type = h.vertex_props[i].first;
            if (type != "uchar" && type != "uint8") continue;
            for (int k = 0; k < kinds; ++k)
                if (h.vertex_props[i].second == p + names[k]) {
                    twice = twice || at[k] >= 0;
                    at[k] = long(i);
                    any = true;
                }
        }
        if (!any) continue;
        const long r = at[0], last = long(h.vertex_props.size()) - 1;
        const bool whole = r >= 0 && at[1] == r + 1 && at[2] == r + 2 && (at[3] < 0 || at[3] == r + 3);
        const bool red_last = r == last && at[1] < 0 && at[2] < 0 && at[3] < 0;
        if (twice || !(whole || red_last))
            detail::fail_line(path, h.vertex_line, "vertex colours of type uchar must be " + p + "red, " + p + "green, " + p + "blue" +
                                              (p.empty() ? " (and alpha)" : "") +
                                              ", each once, together and in that order (or " + p + "red alone, last)");
    }
}

// The PLY header's claims, checked against the bytes after it before PCL allocates for them (returned): every
// element's count × the least bytes one of its records takes must fit what follows the header (and an
// element with records has properties); PCL asserts (an abort) or allocates num_cols × num_rows
// whatever the vertex count says, so they must agree.
PlyHeader check_ply_header(const std::string& bytes, const std::string& path) {
    const PlyHeader h = read_ply_header(bytes, path);
    if (!h.have_vertex) detail::fail_line(path, h.end_line, "no vertex element");
    check_ply_colours(h, path);
    if (h.have_cols || h.have_rows) {
        std::uint64_t vertices = 0;
        for (const PlyHeader::Element& e : h.elements)
            if (e.name == "vertex") vertices = e.count;
        const unsigned long long c = h.have_cols ? h.cols : 1, r = h.have_rows ? h.rows : 1;
        if (c == 0 || vertices % c != 0 || vertices / c != r)  // c · r = vertices, without overflow
            detail::fail_line(path, h.organised_line, "obj_info num_cols x num_rows (" + std::to_string(c) + " x " + std::to_string(r) +
                                                 ") is not the vertex count " + std::to_string(vertices));
    }
    for (int a = 0; a < 3; ++a)
        if (!h.xyz[a]) detail::fail_line(path, h.end_line, std::string("the vertex element has no '") + char('x' + a) + "' property");
    const std::uint64_t left = bytes.size() - h.data_offset;
    std::uint64_t total = 0;
    for (const PlyHeader::Element& e : h.elements) {
        // A record without properties takes no bytes, so no size check bounds its count, and PCL's
        // reader loops once per claimed record (4·10^9 took 12 s; a 150-byte file may claim 2^64 − 1).
        if (e.min_bytes == 0 && e.count > 0)
            detail::fail_line(path, e.line, "element " + e.name + " claims " + std::to_string(e.count) + " records but has no properties");
        std::uint64_t need = 0;
        if (!detail::mul_u64(e.count, e.min_bytes, &need) || total + need < total)
            detail::fail_line(path, e.line, "element " + e.name + " claims " + std::to_string(e.count) + " records: the sizes overflow 64 bits");
        total += need;
        if (total > left)
            detail::fail_line(path, e.line, "element " + e.name + " claims " + std::to_string(e.count) + " records of at least " +
                                       std::to_string(e.min_bytes) + " bytes; the " + std::to_string(left) +
                                       " bytes after the header cannot hold them");
    }
    return h;
}

// An ascii PLY's vertex values, each a number: PCL's reader takes "five" or "1e999" as NaN, which the
// frontends then skip as a missing point (silent garbage). The elements before the vertices take a line
// per record; the vertex element has no lists (read_ply_property), so each of its lines holds one value
// per property.
void check_ply_ascii_values(const std::string& bytes, const PlyHeader& h, const std::string& path) {
    std::size_t pos = h.data_offset, line_no = h.end_line;
    auto next_line = [&](std::string& line) {
        if (pos >= bytes.size()) return false;
        const std::size_t eol = bytes.find('\n', pos);
        line = bytes.substr(pos, (eol == std::string::npos ? bytes.size() : eol) - pos);
        pos = eol == std::string::npos ? bytes.size() : eol + 1;
        if (!line.empty() && line.back() == '\r') line.pop_back();
        ++line_no;
        return true;
    };
    std::string line;
    for (const PlyHeader::Element& e : h.elements) {
        if (e.name != "vertex") {
            for (std::uint64_t k = 0; k < e.count; ++k)
                if (!next_line(line)) detail::fail_line(path, line_no + 1, "end of file in element " + e.name);
            continue;
        }
        for (std::uint64_t k = 0; k < e.count; ++k) {
            if (!next_line(line))
                detail::fail_line(path, line_no + 1, "end of file after " + std::to_string(k) + " of " + std::to_string(e.count) + " vertices");
            const auto tok = detail::split_ws(line);
            if (tok.size() != h.vertex_props.size())
                detail::fail_line(path, line_no, "expected " + std::to_string(h.vertex_props.size()) + " vertex values, found " +
                                                     std::to_string(tok.size()));
            for (const std::string& t : tok) {
                double v;
                if (!detail::parse_double(t, &v))
                    detail::fail_line(path, line_no, "'" + detail::quoted_text(t) + "' is not a number (or overflows a double)");
            }
        }
        return;
    }
}

}  // namespace

PointCloudXYZ read_ply(const std::string& path) {
    const std::string bytes = detail::read_whole_file(path);
    const PlyHeader header = check_ply_header(bytes, path);
    if (header.ascii) check_ply_ascii_values(bytes, header, path);
    pcl::PCLPointCloud2 blob;
    Eigen::Vector4f origin;
    Eigen::Quaternionf orientation;
    int version = 0;
    try {
        QuietPcl quiet;
        pcl::PLYReader reader;
        if (reader.read(path, blob, origin, orientation, version) < 0)
            throw FormatError(path + ": PCL's PLY reader rejected the file");
    } catch (const Error&) {
        throw;
    } catch (const std::exception& e) {
        throw FormatError(path + ": PCL's PLY reader failed: " + e.what());
    }
    // x, y, z read by their own type (PCL's fromPCLPointCloud2 leaves a field of another type, a double x,
    // unset).
    const pcl::PCLPointField* field[3] = {nullptr, nullptr, nullptr};
    for (const auto& f : blob.fields)
        for (int a = 0; a < 3; ++a)
            if (f.name == std::string(1, char('x' + a))) field[a] = &f;
    for (int a = 0; a < 3; ++a) {
        const std::string axis(1, char('x' + a));
        if (!field[a]) throw FormatError(path + ": PCL read no '" + axis + "' vertex property");
        const auto t = field[a]->datatype;
        if (t != pcl::PCLPointField::FLOAT32 && t != pcl::PCLPointField::FLOAT64)
            throw FormatError(path + ": vertex property '" + axis + "' must be float or double");
    }
    const std::size_t n = std::size_t(blob.width) * blob.height;
    if (blob.data.size() < std::uint64_t(n) * blob.point_step || (blob.point_step == 0 && n > 0))
        throw FormatError(path + ": PCL returned " + std::to_string(blob.data.size()) + " bytes for " + std::to_string(n) +
                          " vertices of " + std::to_string(blob.point_step) + " bytes");
    for (int a = 0; a < 3; ++a) {
        const std::size_t size = field[a]->datatype == pcl::PCLPointField::FLOAT64 ? 8 : 4;
        if (std::uint64_t(field[a]->offset) + size > blob.point_step)
            throw FormatError(path + ": vertex property '" + std::string(1, char('x' + a)) + "' lies outside PCL's record");
    }
    PointCloudXYZ out;
    out.xyz.resize(n * 3);
    for (std::size_t i = 0; i < n; ++i)
        for (int a = 0; a < 3; ++a) {
            const std::uint8_t* p = blob.data.data() + i * blob.point_step + field[a]->offset;
            float v;
            if (field[a]->datatype == pcl::PCLPointField::FLOAT64) {
                double d;
                std::memcpy(&d, p, 8);
                v = float(d);
            } else {
                std::memcpy(&v, p, 4);
            }
            out.xyz[3 * i + std::size_t(a)] = v;
        }
    return out;
}

// PCL's cloud writer declares an empty "element face 0" without the vertex_indices property a face
// element has; VTK 9.1's vtkPLYReader (ParaView) aborts with a double free on such a file once the
// vertices carry more properties than x y z and colour. The line is turned into a comment of the same
// length in place ("element" → "comment"): the element has no records, so the data does not move.
// Returns < 0 if the file cannot be patched.
int drop_empty_face_element(const std::string& file) {
    std::FILE* f = std::fopen(file.c_str(), "r+b");
    if (!f) return -1;
    std::string head(1 << 16, '\0');
    head.resize(std::fread(&head[0], 1, head.size(), f));
    const std::size_t end = head.find("\nend_header");
    const std::size_t at = head.find("\nelement face 0\n");
    int rc = 0;
    if (end != std::string::npos && at != std::string::npos && at < end)
        rc = std::fseek(f, long(at + 1), SEEK_SET) == 0 && std::fwrite("comment", 1, 7, f) == 7 ? 0 : -1;
    return std::fclose(f) == 0 ? rc : -1;
}

// PCL's PLY writer refuses a cloud without points. An export of no voxels is a file of no vertices with
// the properties of every other export: PCL writes one point, which is then cut off, its count set to 0
// and the cloud's shape (obj_info num_cols 1, num_rows 1) dropped.
int make_empty_ply(const std::string& file) {
    std::string bytes;
    try {
        bytes = detail::read_whole_file(file);
    } catch (const Error&) {
        return -1;
    }
    const std::size_t end = bytes.find("end_header\n");
    if (end == std::string::npos) return -1;
    bytes.resize(end + std::strlen("end_header\n"));
    for (const char* line : {"\nobj_info num_cols 1\n", "\nobj_info num_rows 1\n"}) {
        const std::size_t at = bytes.find(line);
        if (at != std::string::npos) bytes.erase(at, std::strlen(line) - 1);
    }
    const std::size_t count = bytes.find("\nelement vertex 1\n");
    if (count == std::string::npos) return -1;
    bytes.replace(count, std::strlen("\nelement vertex 1\n"), "\nelement vertex 0\n");
    std::FILE* f = std::fopen(file.c_str(), "wb");
    if (!f) return -1;
    const bool written = std::fwrite(bytes.data(), 1, bytes.size(), f) == bytes.size();
    return std::fclose(f) == 0 && written ? 0 : -1;
}

ExportStats export_ply(const Map& map, const std::string& path, const ExportOptions& options) {
    ExportStats stats;
    auto cloud = to_pcl_cloud_rgb(map, options, &stats);
    const bool empty = cloud.empty();
    if (empty) cloud.push_back(PointCrmRgb{});
    pcl::PCLPointCloud2 blob;
    pcl::toPCLPointCloud2(cloud, blob);
    write_atomic(
        path, "export_ply", empty ? 0 : cloud.size(),
        [&](const std::string& tmp) {
            pcl::PLYWriter writer;
            // Binary little-endian, no 'camera' element (a PCL extension other viewers do not expect).
            int rc = writer.write(tmp, blob, Eigen::Vector4f::Zero(), Eigen::Quaternionf::Identity(), true, false);
            if (rc >= 0) rc = drop_empty_face_element(tmp);
            if (rc >= 0 && empty) rc = make_empty_ply(tmp);
            return rc;
        },
        [](const std::string& tmp) { return read_ply(tmp).size(); });
    return stats;
}

ExportStats export_pcd(const Map& map, const std::string& path, const ExportOptions& options) {
    ExportStats stats;
    const auto cloud = to_pcl_cloud(map, options, &stats);
    write_atomic(
        path, "export_pcd", cloud.size(), [&](const std::string& tmp) { return pcl::io::savePCDFileBinary(tmp, cloud); },
        [](const std::string& tmp) { return read_pcd(tmp).size(); });
    return stats;
}

#else

bool have_pcl() { return false; }

PointCloudXYZ read_ply(const std::string& path) {
    throw BackendError("read_ply " + path + ": this build of crmap has no PCL support (install libpcl-dev and rebuild)");
}

ExportStats export_ply(const Map&, const std::string& path, const ExportOptions&) {
    throw BackendError("export_ply " + path + ": this build of crmap has no PCL support (install libpcl-dev and rebuild)");
}

ExportStats export_pcd(const Map&, const std::string& path, const ExportOptions&) {
    throw BackendError("export_pcd " + path + ": this build of crmap has no PCL support (install libpcl-dev and rebuild)");
}

#endif

}  // namespace sensors
}  // namespace crmap
