// The exchange layer for Python: a robot's sender tapping its integrator's factors, a teammate's receiver
// applying packets into its own map, and the simulated lossy link between them (docs/exchange.md and
// docs/exchange-protocol.md). Voxel mode only: scan packets are the CLI's (`crmap exchange-sim --mode`).
//
// Threading: a DeltaSender is fed by its integrator's factor sink, which runs inside an integration
// (the map held exclusively, the GIL released), and drained by poll(); one mutex per Python sender
// serialises the two. A DeltaReceiver's calls take its own mutex, and apply() then the map's lock
// exclusively (receiver before map; the sink takes map before sender, never the reverse, so no cycle).
// No thread waits on either mutex while holding the GIL, and none takes the GIL while holding one.
#include <algorithm>
#include <cmath>
#include <memory>
#include <mutex>
#include <string>
#include <utility>
#include <vector>

#include "bind.h"
#include "crmap/errors.h"
#include "crmap/exchange/channel.h"
#include "crmap/exchange/policy.h"
#include "crmap/exchange/receiver.h"
#include "crmap/exchange/sender.h"

namespace crmap_py {

namespace {

namespace ex = crmap::exchange;

ex::TeamKey key_arg(const py::bytes& key) {
    const std::string k = key;
    if (k.size() != std::tuple_size<ex::TeamKey>::value)
        throw py::value_error("key: expected 32 bytes (team_key_from_passphrase or 32 random bytes), got " +
                              std::to_string(k.size()));
    ex::TeamKey out{};
    std::copy(k.begin(), k.end(), out.begin());
    return out;
}

// A packet argument: any buffer of bytes (bytes, bytearray, memoryview, a uint8 array), copied.
std::vector<std::uint8_t> packet_arg(const py::buffer& packet) {
    const py::buffer_info info = packet.request();
    if (info.ndim != 1 || info.itemsize != 1 || info.strides[0] != 1)
        throw py::type_error("packet: expected bytes (a contiguous one-dimensional buffer of bytes)");
    const auto* p = static_cast<const std::uint8_t*>(info.ptr);
    return std::vector<std::uint8_t>(p, p + info.size);
}

py::list packet_list(const std::vector<std::vector<std::uint8_t>>& packets) {
    py::list out;
    for (const auto& p : packets) out.append(py::bytes(reinterpret_cast<const char*>(p.data()), p.size()));
    return out;
}

// A DeltaSender as its integrator's factor sink feeds it.
struct SenderBox {
    std::mutex mutex;
    ex::DeltaSender sender;
    double clock_s = 0.0;  // the time add() stamps the integrator's factors with
    SenderBox(const crmap::Map& map, const ex::SenderOptions& options, const ex::TeamKey& key) : sender(map, options, key) {}
};

struct PySender {
    std::shared_ptr<SenderBox> box;
    BoundIntegrator* integ = nullptr;
    PySender() = default;
    PySender(const PySender&) = delete;
    PySender& operator=(const PySender&) = delete;
    // Detaches from the integrator (under its map's lock, as BoundIntegrator's destructor takes it: every
    // holder of that lock runs without the GIL), so a dropped sender stops collecting factors.
    ~PySender() {
        if (!integ || !integ->integ) return;
        std::unique_lock<std::shared_mutex> hold(integ->owner->lock);
        integ->integ->set_factor_sink({});
        integ->feeds_sender = false;
    }
};

// Runs fn(object) with the GIL released and the object's mutex held (the rule of the file comment).
template <class T, class F>
auto holding(std::mutex& mutex, T& object, F&& fn) -> decltype(fn(object)) {
    py::gil_scoped_release nogil;
    std::lock_guard<std::mutex> hold(mutex);
    return fn(object);
}

template <class F>
auto with_sender(const PySender& s, F&& fn) -> decltype(fn(s.box->sender)) {
    return holding(s.box->mutex, s.box->sender, std::forward<F>(fn));
}

py::dict sender_stats(const ex::SenderStats& s) {
    py::dict d;
    d["factors_added"] = s.factors_added;
    d["factors_sent"] = s.factors_sent;
    d["scans_sent"] = s.scans_sent;
    d["packets_sent"] = s.packets_sent;
    d["bytes_sent"] = s.bytes_sent;
    d["factors_out_of_range"] = s.factors_out_of_range;
    return d;
}

struct PyReceiver {
    std::mutex mutex;
    BoundIntegrator* integ = nullptr;
    std::unique_ptr<ex::DeltaReceiver> receiver;
};

template <class F>
auto with_receiver(PyReceiver& r, F&& fn) -> decltype(fn(*r.receiver)) {
    return holding(r.mutex, *r.receiver, std::forward<F>(fn));
}

// with_receiver for what changes its map: the map's lock taken exclusively too (receiver, then map).
template <class F>
auto applying(PyReceiver& r, F&& fn) -> decltype(fn(*r.receiver)) {
    return with_receiver(r, [&](ex::DeltaReceiver& d) {
        std::unique_lock<std::shared_mutex> map_hold(r.integ->owner->lock);
        return fn(d);
    });
}

py::dict receiver_stats(const ex::ReceiverStats& s) {
    py::dict d;
    d["packets"] = s.packets;
    d["applied"] = s.applied;
    d["duplicate"] = s.duplicate;
    d["stale"] = s.stale;
    d["bad_tag"] = s.bad_tag;
    d["malformed"] = s.malformed;
    d["wrong_version"] = s.wrong_version;
    d["unknown_origin"] = s.unknown_origin;
    d["own_origin"] = s.own_origin;
    d["wrong_resolution"] = s.wrong_resolution;
    d["unsupported"] = s.unsupported;
    d["overloaded"] = s.overloaded;
    d["factors_applied"] = s.factors_applied;
    d["scans_applied"] = s.scans_applied;
    d["sessions_started"] = s.sessions_started;
    d["sessions_resumed"] = s.sessions_resumed;
    d["chunks_applied"] = s.chunks_applied;
    return d;
}

py::dict channel_stats(const ex::ChannelStats& s) {
    py::dict d;
    d["sent"] = s.sent;
    d["copies"] = s.copies;
    d["lost"] = s.lost;
    d["rate_dropped"] = s.rate_dropped;
    d["duplicated"] = s.duplicated;
    d["delivered"] = s.delivered;
    d["queue_dropped"] = s.queue_dropped;
    return d;
}

void bind_sender(py::module_& m) {
    const ex::SenderOptions so;
    py::class_<PySender>(m, "DeltaSender",
                         "A robot's sender (docs/exchange.md): it taps its Integrator's factors (every integration "
                         "through that Integrator reports them here, stamped with clock_s), keeps them as quantised "
                         "evidence per voxel, and poll() emits authenticated packets under the byte budget, heaviest "
                         "evidence first. One sender per Integrator; dropping the sender detaches it.")
        .def(py::init([](BoundIntegrator& integ, const py::bytes& key, Whole<std::uint16_t> origin, Whole<std::size_t> payload_bytes,
                         Whole<std::size_t> tag_bytes, Real budget_bytes_per_s, Real ageing_s, Whole<int> code_bits,
                         Real max_abs_log_ratio, Whole<std::uint32_t> session, Whole<std::uint32_t> first_sequence,
                         Whole<std::uint32_t> session_packets, Whole<std::size_t> max_owed_voxels) {
                 ex::SenderOptions o;
                 o.origin = origin.value;
                 o.payload_bytes = payload_bytes.value;
                 o.tag_bytes = tag_bytes.value;
                 o.budget_bytes_per_s = budget_bytes_per_s.value;
                 o.ageing_s = ageing_s.value;
                 o.codec.code_bits = code_bits.value;
                 o.codec.max_abs_log_ratio = max_abs_log_ratio.value;
                 o.session = session.value;
                 o.first_sequence = first_sequence.value;
                 o.session_packets = session_packets.value;
                 o.max_owed_voxels = max_owed_voxels.value;
                 const ex::TeamKey k = key_arg(key);
                 auto s = std::make_unique<PySender>();
                 py::gil_scoped_release nogil;
                 std::unique_lock<std::shared_mutex> hold(integ.owner->lock);
                 if (integ.feeds_sender) throw crmap::ConfigError("DeltaSender: this Integrator already feeds a DeltaSender");
                 s->box = std::make_shared<SenderBox>(integ.owner->map, o, k);  // the map's voxel size
                 std::shared_ptr<SenderBox> box = s->box;
                 integ.integ->set_factor_sink([box](const crmap::AppliedFactor* f, std::size_t n) {
                     std::lock_guard<std::mutex> lock(box->mutex);
                     box->sender.add(f, n, box->clock_s);
                 });
                 integ.feeds_sender = true;
                 s->integ = &integ;
                 return s;
             }),
             py::arg("integrator"), py::arg("key"), py::arg("origin"), py::arg("payload_bytes") = so.payload_bytes,
             py::arg("tag_bytes") = so.tag_bytes, py::arg("budget_bytes_per_s") = so.budget_bytes_per_s,
             py::arg("ageing_s") = so.ageing_s, py::arg("code_bits") = so.codec.code_bits,
             py::arg("max_abs_log_ratio") = so.codec.max_abs_log_ratio, py::arg("session") = so.session,
             py::arg("first_sequence") = so.first_sequence, py::arg("session_packets") = so.session_packets,
             py::arg("max_owed_voxels") = so.max_owed_voxels, py::keep_alive<1, 2>(),
             "key: 32 bytes (team_key_from_passphrase, or random bytes shared by the team); origin: this robot's "
             "number, which its teammates' receivers list (no default: two robots must not share one). payload_bytes: whole "
             "packets, tag included (0: as large as the format allows); session 0 draws a random one. Raises ConfigError for "
             "invalid options or an Integrator that already feeds a sender.")
        .def(
            "poll",
            [](PySender& s, double now_s) {
                auto packets = with_sender(s, [&](ex::DeltaSender& d) {
                    auto p = d.poll(now_s);  // refuses a time that is not finite, changing nothing
                    s.box->clock_s = now_s;
                    return p;
                });
                return packet_list(packets);
            },
            py::arg("now_s"),
            "The packets (bytes) the budget allows at now_s, all pending evidence when unlimited; also sets clock_s "
            "to now_s.")
        .def_property(
            "clock_s", [](PySender& s) { return with_sender(s, [&](ex::DeltaSender&) { return s.box->clock_s; }); },
            [](PySender& s, double t) {
                // Checked here, not when the integrator's factors arrive: a sink that refused them would
                // leave the map integrated and its evidence unsent.
                if (!std::isfinite(t)) throw crmap::ConfigError("DeltaSender.clock_s: must be finite, got " + std::to_string(t));
                with_sender(s, [&](ex::DeltaSender&) { s.box->clock_s = t; });
            },
            "The time (s) factors from the Integrator are added at (their age orders the packets); poll(now_s) sets it.")
        .def_property_readonly("pending_factors",
                               [](PySender& s) { return with_sender(s, [](ex::DeltaSender& d) { return d.pending_factors(); }); })
        .def_property_readonly("session", [](PySender& s) { return with_sender(s, [](ex::DeltaSender& d) { return d.session(); }); },
                               "The session the next packet carries.")
        .def_property_readonly("origin", [](PySender& s) { return s.box->sender.options().origin; })
        .def_property_readonly("voxel_size_m", [](PySender& s) { return s.box->sender.options().voxel_size_m; })
        .def_property_readonly(
            "stats", [](PySender& s) { return sender_stats(with_sender(s, [](ex::DeltaSender& d) { return d.stats(); })); },
            "Counters: factors_added, factors_sent, scans_sent, packets_sent, bytes_sent, factors_out_of_range.");
}

void bind_receiver(py::module_& m) {
    const ex::ReceiverOptions ro;
    py::class_<PyReceiver>(m, "DeltaReceiver",
                           "A teammate's receiver (docs/exchange-protocol.md): receive() authenticates, deduplicates and "
                           "stages each packet; apply() multiplies the staged evidence into the Integrator's map (never "
                           "into a sender it feeds), each packet at most once per origin and session.")
        .def(py::init([](BoundIntegrator& integ, const py::bytes& key, Whole<std::uint16_t> own_origin, std::vector<std::uint16_t> team,
                         Whole<std::size_t> tag_bytes, Whole<std::uint32_t> window, Whole<std::size_t> max_staged_factors,
                         Whole<std::size_t> max_staged_packets, Whole<std::size_t> apply_chunk_factors, Whole<std::size_t> retired_sessions) {
                 ex::ReceiverOptions o;
                 o.own_origin = own_origin.value;
                 o.team = std::move(team);
                 o.tag_bytes = tag_bytes.value;
                 o.window = window.value;
                 o.max_staged_factors = max_staged_factors.value;
                 o.max_staged_packets = max_staged_packets.value;
                 o.apply_chunk_factors = apply_chunk_factors.value;
                 o.retired_sessions = retired_sessions.value;
                 const ex::TeamKey k = key_arg(key);
                 auto r = std::make_unique<PyReceiver>();
                 r->integ = &integ;
                 r->receiver = std::make_unique<ex::DeltaReceiver>(*integ.integ, o, k);  // reads the fixed voxel size
                 return r;
             }),
             py::arg("integrator"), py::arg("key"), py::arg("own_origin"), py::arg("team"),
             py::arg("tag_bytes") = ro.tag_bytes, py::arg("window") = ro.window,
             py::arg("max_staged_factors") = ro.max_staged_factors, py::arg("max_staged_packets") = ro.max_staged_packets,
             py::arg("apply_chunk_factors") = ro.apply_chunk_factors, py::arg("retired_sessions") = ro.retired_sessions,
             py::keep_alive<1, 2>(),
             "own_origin: this robot's number (its own packets, relayed back, are refused); team: the origins "
             "accepted, not empty. Raises ConfigError for invalid options.")
        .def(
            "receive",
            [](PyReceiver& r, const py::buffer& packet) {
                const std::vector<std::uint8_t> p = packet_arg(packet);
                return ex::to_string(with_receiver(r, [&](ex::DeltaReceiver& d) { return d.receive(p.data(), p.size()); }));
            },
            py::arg("packet"),
            "Stages one packet as it came off the link; returns its status: 'applied' (staged), 'duplicate', 'stale', "
            "'bad tag', 'malformed', 'wrong version', 'unknown origin', 'own origin', 'wrong resolution', 'unsupported' "
            "or 'overloaded'. Never raises for bad packets.")
        .def(
            "apply",
            [](PyReceiver& r) { return applying(r, [](ex::DeltaReceiver& d) { return d.apply(); }); },
            "Applies every staged packet into the map, in (origin, session, sequence) order; returns the "
            "IntegrationStats. If the map refuses a chunk (its voxel budget: CapacityError) the chunks before it stay "
            "applied and the rest is dropped, never applied twice.")
        .def(
            "receive_and_apply",
            [](PyReceiver& r, const py::iterable& packets) {
                std::vector<std::vector<std::uint8_t>> copies;
                for (const py::handle p : packets) copies.push_back(packet_arg(py::reinterpret_borrow<py::buffer>(p)));
                const ex::ReceiveReport report = applying(r, [&](ex::DeltaReceiver& d) { return ex::receive_and_apply(d, copies); });
                py::dict d;
                d["packets"] = report.packets;
                d["accepted"] = report.accepted;
                d["refused"] = report.refused;
                d["integration"] = report.integration;
                return d;
            },
            py::arg("packets"),
            "receive() each packet, then apply(); a packet refused as 'overloaded' (more evidence than the "
            "receiver stages at once, such as one dense frame's) is received again after applying what is "
            "staged (one larger than the cap by itself stays refused). Returns {'packets', 'accepted', 'refused', "
            "'integration': IntegrationStats}.")
        .def(
            "staged_factors",
            [](PyReceiver& r, std::uint16_t origin) { return with_receiver(r, [&](ex::DeltaReceiver& d) { return d.staged_factors(origin); }); },
            py::arg("origin"), "Evidence of `origin` staged now (factors).")
        .def(
            "save_state",
            [](PyReceiver& r) {
                const auto bytes = with_receiver(r, [](ex::DeltaReceiver& d) { return d.save_state(); });
                return py::bytes(reinterpret_cast<const char*>(bytes.data()), bytes.size());
            },
            "The deduplication state of the packets applied so far, as checked bytes: persist it before the map "
            "(docs/exchange-protocol.md), restore it after a restart so no packet is applied twice.")
        .def(
            "restore_state",
            [](PyReceiver& r, const py::buffer& state) {
                const std::vector<std::uint8_t> s = packet_arg(state);
                with_receiver(r, [&](ex::DeltaReceiver& d) { d.restore_state(s.data(), s.size()); });
            },
            py::arg("state"),
            "Replaces the deduplication state with save_state()'s bytes. Raises FormatError for bytes that are not "
            "such a state, ConfigError for another window or while packets are staged; the receiver is then unchanged.")
        .def_property_readonly(
            "stats", [](PyReceiver& r) { return receiver_stats(with_receiver(r, [](ex::DeltaReceiver& d) { return d.stats(); })); },
            "Counters: packets, by status (applied, duplicate, stale, bad_tag, ...), factors_applied, sessions_started, "
            "sessions_resumed, chunks_applied.");
}

void bind_channel(py::module_& m) {
    const ex::ChannelOptions co;
    // Called with the GIL held and never blocking, so the GIL serialises each channel's calls.
    py::class_<ex::LossyChannel>(m, "LossyChannel",
                                 "A simulated one-way lossy broadcast link (seeded): loss per copy, Gilbert-Elliott "
                                 "bursts, radio repeats, duplication, delay (reordering) and a rate limit.")
        .def(py::init([](Real loss, Real burst_enter, Real burst_exit, Whole<int> repeats, Real duplicate, Real max_delay_s,
                         Real rate_bytes_per_s, Whole<std::uint64_t> seed, Whole<std::size_t> max_pending_packets,
                         Whole<std::size_t> max_pending_bytes) {
                 ex::ChannelOptions o;
                 o.loss = loss.value;
                 o.burst_enter = burst_enter.value;
                 o.burst_exit = burst_exit.value;
                 o.repeats = repeats.value;
                 o.duplicate = duplicate.value;
                 o.max_delay_s = max_delay_s.value;
                 o.rate_bytes_per_s = rate_bytes_per_s.value;
                 o.seed = seed.value;
                 o.max_pending_packets = max_pending_packets.value;
                 o.max_pending_bytes = max_pending_bytes.value;
                 return std::make_unique<ex::LossyChannel>(o);
             }),
             py::arg("loss") = co.loss, py::arg("burst_enter") = co.burst_enter, py::arg("burst_exit") = co.burst_exit,
             py::arg("repeats") = co.repeats, py::arg("duplicate") = co.duplicate, py::arg("max_delay_s") = co.max_delay_s,
             py::arg("rate_bytes_per_s") = co.rate_bytes_per_s, py::arg("seed") = co.seed,
             py::arg("max_pending_packets") = co.max_pending_packets, py::arg("max_pending_bytes") = co.max_pending_bytes,
             "Raises ConfigError naming the first invalid option.")
        .def(
            "send", [](ex::LossyChannel& c, const py::buffer& packet, double now_s) { c.send(packet_arg(packet), now_s); },
            py::arg("packet"), py::arg("now_s"), "Puts a packet on the air at now_s.")
        .def(
            "receive", [](ex::LossyChannel& c, double now_s) { return packet_list(c.receive(now_s)); }, py::arg("now_s"),
            "Every delivery due by now_s (bytes), earliest first.")
        .def_property_readonly("pending", &ex::LossyChannel::pending, "Copies sent and not yet delivered.")
        .def_property_readonly("stats", [](const ex::LossyChannel& c) { return channel_stats(c.stats()); },
                               "Counters: sent, copies, lost, rate_dropped, duplicated, delivered, queue_dropped.");
}

}  // namespace

void bind_exchange(py::module_& m) {
    m.def(
        "team_key_from_passphrase",
        [](const std::string& passphrase) {
            const ex::TeamKey k = ex::team_key_from_passphrase(passphrase);
            return py::bytes(reinterpret_cast<const char*>(k.data()), k.size());
        },
        py::arg("passphrase"),
        "A 32-byte team key from a passphrase (BLAKE2b; for tests and simulations: real teams share 32 random bytes).");
    bind_sender(m);
    bind_receiver(m);
    bind_channel(m);
}

}  // namespace crmap_py
