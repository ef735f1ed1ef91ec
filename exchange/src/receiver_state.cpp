// The receiver's saved state (receiver.h): its replay windows as checked, versioned bytes, and the
// atomic file those bytes are persisted in.
#include <fcntl.h>
#include <sys/stat.h>
#include <sodium.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <map>
#include <string>

#include "crmap/errors.h"
#include "crmap/files.h"
#include "crmap/exchange/receiver.h"
#include "crypto.h"
#include "wire.h"

namespace crmap {
namespace exchange {

using wire::put_u16;
using wire::put_u32;
using wire::put_u64;

// ---------------------------------------------------------------------------------------------------
// Receiver state

namespace {

constexpr char kStateMagic[8] = {'C', 'R', 'M', 'R', 'X', 'W', 'I', 'N'};
// Version 2 keeps each superseded session's highest sequence (a packet beyond it resumes the session);
// version 1 kept only the session, and its superseded sessions stay Stale for good when restored.
constexpr std::uint32_t kStateVersion = 2;
constexpr std::size_t kStateCheckBytes = 32;  // BLAKE2b-256 of everything before it

// Reads little-endian fields, throwing FormatError with the offset when the bytes run out.
class StateReader {
public:
    StateReader(const std::uint8_t* data, std::size_t size) : data_(data), size_(size) {}
    std::size_t offset() const { return pos_; }
    std::size_t left() const { return size_ - pos_; }
    std::uint64_t get(int bytes, const char* what) {
        if (left() < std::size_t(bytes))
            throw FormatError("receiver state: " + std::string(what) + " at offset " + std::to_string(pos_) + " runs past the end (" +
                              std::to_string(size_) + " bytes)");
        std::uint64_t v = 0;
        for (int b = 0; b < bytes; ++b) v |= std::uint64_t(data_[pos_ + std::size_t(b)]) << (8 * b);
        pos_ += std::size_t(bytes);
        return v;
    }
    // Fails unless `count` items of `each` bytes are still there (checked, before anything is allocated).
    void need(std::uint64_t count, std::size_t each, const char* what) const {
        if (count > left() / each)
            throw FormatError("receiver state: " + std::string(what) + " at offset " + std::to_string(pos_) + " claims " +
                              std::to_string(count) + " items of " + std::to_string(each) + " bytes, only " +
                              std::to_string(left()) + " bytes are left");
    }

private:
    const std::uint8_t* data_;
    std::size_t size_;
    std::size_t pos_ = 0;
};

}  // namespace

// Layout (little-endian): magic "CRMRXWIN", u32 version, u32 window, u32 origins, then per origin in
// ascending order: u16 origin, u32 session, u32 highest, u16 retired count, per retired session (oldest
// first) u32 session, u32 highest and u8 resumable (0 or 1; version 1: the u32 session alone), u64 ×
// window/64 bits of the window; then the BLAKE2b-256 of all that.
std::vector<std::uint8_t> DeltaReceiver::save_state() const {
    // Staged packets are not applied yet: leave them out, so that a copy received after a restore is
    // applied (their bits cleared; a session they started stays, with an empty window).
    std::map<std::uint16_t, Window> windows;
    for (const auto& kv : windows_)
        if (kv.second.any) windows.emplace(kv.first, kv.second);
    for (const Staged& sp : staged_) {
        Window& w = windows.at(sp.id.origin);
        if (w.session != sp.id.session) continue;  // superseded since: its packets are Stale anyway
        const std::uint32_t b = sp.id.sequence & (options_.window - 1);
        if (w.highest - sp.id.sequence < options_.window) w.seen[b / 64] &= ~(std::uint64_t(1) << (b % 64));
    }
    std::vector<std::uint8_t> out(kStateMagic, kStateMagic + sizeof kStateMagic);
    put_u32(out, kStateVersion);
    put_u32(out, options_.window);
    put_u32(out, std::uint32_t(windows.size()));
    for (const auto& [origin, w] : windows) {
        put_u16(out, origin);
        put_u32(out, w.session);
        put_u32(out, w.highest);
        put_u16(out, std::uint16_t(w.retired.size()));  // retired_sessions of them at most
        for (const Retired& r : w.retired) {
            put_u32(out, r.session);
            put_u32(out, r.highest);
            out.push_back(r.resumable ? 1 : 0);
        }
        for (std::uint64_t word : w.seen) put_u64(out, word);
    }
    unsigned char check[kStateCheckBytes];
    crypto::ensure_sodium();
    crypto_generichash(check, sizeof check, out.data(), out.size(), nullptr, 0);
    out.insert(out.end(), check, check + sizeof check);
    return out;
}

void DeltaReceiver::restore_state(const std::uint8_t* data, std::size_t size) {
    if (!staged_.empty())
        throw ConfigError("receiver: restore_state with " + std::to_string(staged_.size()) +
                          " packets staged; restore before receiving");
    const std::size_t fixed = sizeof kStateMagic + 12;
    if (data == nullptr || size < fixed + kStateCheckBytes)
        throw FormatError("receiver state: " + std::to_string(size) + " bytes, fewer than the " +
                          std::to_string(fixed + kStateCheckBytes) + " of an empty state");
    if (std::memcmp(data, kStateMagic, sizeof kStateMagic) != 0)
        throw FormatError("receiver state: offset 0 does not hold the magic CRMRXWIN: not a receiver state");
    const std::size_t body = size - kStateCheckBytes;
    unsigned char check[kStateCheckBytes];
    crypto::ensure_sodium();
    crypto_generichash(check, sizeof check, data, body, nullptr, 0);
    if (sodium_memcmp(check, data + body, kStateCheckBytes) != 0)
        throw FormatError("receiver state: the BLAKE2b check at offset " + std::to_string(body) +
                          " does not match the content: corrupted or truncated");
    StateReader r(data, body);
    r.get(8, "magic");
    const std::uint64_t version = r.get(4, "version");
    if (version != 1 && version != kStateVersion)
        throw FormatError("receiver state: version " + std::to_string(version) + " at offset 8, this library reads versions 1 to " +
                          std::to_string(kStateVersion));
    const std::size_t retired_bytes = version == 1 ? 4 : 9;
    const std::uint64_t window = r.get(4, "window");
    if (window != options_.window)
        throw ConfigError("receiver state: saved with a window of " + std::to_string(window) + ", this receiver's is " +
                          std::to_string(options_.window));
    const std::uint64_t origins = r.get(4, "origin count");
    const std::size_t words = options_.window / 64;
    const std::size_t least_per_origin = 12 + 8 * words;
    r.need(origins, least_per_origin, "origin count");
    std::unordered_map<std::uint16_t, Window> windows;
    long previous = -1;
    for (std::uint64_t n = 0; n < origins; ++n) {
        const std::size_t at = r.offset();
        const auto origin = std::uint16_t(r.get(2, "origin"));
        if (long(origin) <= previous)
            throw FormatError("receiver state: origin " + std::to_string(origin) + " at offset " + std::to_string(at) +
                              " is not above the one before (origins are stored once each, ascending)");
        previous = origin;
        Window w;
        w.any = true;
        w.session = std::uint32_t(r.get(4, "session"));
        w.highest = std::uint32_t(r.get(4, "highest sequence"));
        const std::uint64_t retired = r.get(2, "retired session count");
        r.need(retired, retired_bytes, "retired session count");
        w.retired.resize(std::size_t(retired));
        for (Retired& s : w.retired) {
            s.session = std::uint32_t(r.get(4, "retired session"));
            s.resumable = false;
            if (version == 1) continue;
            s.highest = std::uint32_t(r.get(4, "retired session's highest sequence"));
            const std::size_t flag_at = r.offset();
            const std::uint64_t flag = r.get(1, "retired session's resumable flag");
            if (flag > 1)
                throw FormatError("receiver state: the resumable flag at offset " + std::to_string(flag_at) + " is " +
                                  std::to_string(flag) + ", not 0 or 1");
            s.resumable = flag == 1;
        }
        if (w.retired.size() > options_.retired_sessions)  // keep the newest, as receive() would
            w.retired.erase(w.retired.begin(), w.retired.begin() + long(w.retired.size() - options_.retired_sessions));
        r.need(words, 8, "window bits");
        w.seen.resize(words);
        for (std::uint64_t& word : w.seen) word = r.get(8, "window bits");
        windows.emplace(origin, std::move(w));
    }
    if (r.left() != 0)
        throw FormatError("receiver state: " + std::to_string(r.left()) + " bytes after the last origin at offset " +
                          std::to_string(r.offset()));
    windows_ = std::move(windows);
}

// ---------------------------------------------------------------------------------------------------
// Receiver state files

void write_receiver_state(const std::string& path, const std::vector<std::uint8_t>& bytes) {
    write_file_atomic(path, bytes.data(), bytes.size(), "receiver state");
}

std::vector<std::uint8_t> read_receiver_state(const std::string& path, std::size_t max_bytes) {
    const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0) throw IoError("receiver state " + path + ": cannot open: " + std::strerror(errno));
    struct stat st;
    std::string wrong;
    if (::fstat(fd, &st) != 0)
        wrong = std::string("cannot stat: ") + std::strerror(errno);
    else if (S_ISDIR(st.st_mode))
        wrong = "is a directory, not a file";
    else if (S_ISREG(st.st_mode) && std::uint64_t(st.st_size) > max_bytes)
        wrong = std::to_string(st.st_size) + " bytes, more than the " + std::to_string(max_bytes) + " a state may have";
    if (!wrong.empty()) {
        ::close(fd);
        throw IoError("receiver state " + path + ": " + wrong);
    }
    // A pipe or a device is read up to the same bound: nothing here grows without one.
    std::vector<std::uint8_t> out;
    unsigned char buf[65536];
    for (;;) {
        const ssize_t n = ::read(fd, buf, sizeof buf);
        if (n == 0) break;
        if (n < 0) {
            if (errno == EINTR) continue;
            const std::string why = std::strerror(errno);
            ::close(fd);
            throw IoError("receiver state " + path + ": read failed after " + std::to_string(out.size()) + " bytes: " + why);
        }
        if (out.size() + std::size_t(n) > max_bytes) {
            ::close(fd);
            throw IoError("receiver state " + path + ": more than the " + std::to_string(max_bytes) + " bytes a state may have");
        }
        out.insert(out.end(), buf, buf + n);
    }
    ::close(fd);
    return out;
}

}  // namespace exchange
}  // namespace crmap
