// crmap exchange-relay (relay_cmd.h).
#include "relay_cmd.h"

#include <nlohmann/json.hpp>

#include <chrono>
#include <csignal>
#include <cstdio>

#include "crmap/errors.h"
#include "crmap/exchange/relay.h"

namespace crmap_cli {

namespace {

volatile std::sig_atomic_t g_stop = 0;

void on_signal(int) { g_stop = 1; }

crmap::exchange::UdpEndpoint parse_endpoint(const std::string& text, const char* what) {
    const auto colon = text.rfind(':');
    if (colon == std::string::npos || colon == 0 || colon + 1 == text.size())
        throw crmap::ConfigError(std::string(what) + ": '" + text + "' is not HOST:PORT");
    const std::string port = text.substr(colon + 1);
    if (port.find_first_not_of("0123456789") != std::string::npos || port.size() > 5 || std::stoul(port) > 65535)
        throw crmap::ConfigError(std::string(what) + ": port '" + port + "' is not in 0..65535");
    return {text.substr(0, colon), std::uint16_t(std::stoul(port))};
}

nlohmann::json to_json(const crmap::exchange::ChannelStats& s) {
    return {{"sent", s.sent},       {"copies", s.copies},         {"lost", s.lost},
            {"rate_dropped", s.rate_dropped}, {"duplicated", s.duplicated}, {"delivered", s.delivered},
            {"queue_dropped", s.queue_dropped}};
}

}  // namespace

int run_exchange_relay(const RelayCommandOptions& o) {
    namespace ex = crmap::exchange;
    if (!(o.idle_exit_s >= 0.0) || !(o.max_time_s >= 0.0)) throw crmap::ConfigError("exchange-relay: --idle-exit and --max-time must be >= 0");
    ex::RelayOptions ro;
    ro.listen = parse_endpoint(o.listen, "--listen");
    for (const std::string& t : o.to) ro.forward_to.push_back(parse_endpoint(t, "--to"));
    ro.faults.loss = o.loss;
    ro.faults.burst_enter = o.burst_enter;
    ro.faults.burst_exit = o.burst_exit;
    ro.faults.repeats = o.repeats;
    ro.faults.duplicate = o.duplicate;
    ro.faults.max_delay_s = o.max_delay_s;
    ro.faults.rate_bytes_per_s = o.rate_bytes_per_s;
    ro.faults.seed = o.seed;
    ro.broadcast = o.broadcast;
    ro.max_queue_packets = o.max_queue_packets;
    ro.max_queue_bytes = o.max_queue_bytes;
    ex::UdpRelay relay(ro);
    const ex::UdpEndpoint at = relay.local();
    std::printf("listening %s:%u\n", at.host.c_str(), unsigned(at.port));
    std::fflush(stdout);

    std::signal(SIGINT, on_signal);
    std::signal(SIGTERM, on_signal);
    using clock = std::chrono::steady_clock;
    const auto start = clock::now();
    auto last_arrival = start;
    bool any = false;
    auto seconds_since = [](clock::time_point t) { return std::chrono::duration<double>(clock::now() - t).count(); };
    while (!g_stop) {
        if (relay.step(5) > 0) {
            last_arrival = clock::now();
            any = true;
        }
        if (o.max_time_s > 0.0 && seconds_since(start) >= o.max_time_s) break;
        // Idle: nothing arrived for a while and nothing is held back by a delay.
        if (o.idle_exit_s > 0.0 && any && relay.pending() == 0 && seconds_since(last_arrival) >= o.idle_exit_s) break;
    }
    const auto s = relay.stats();
    nlohmann::json links = nlohmann::json::array();
    for (std::size_t i = 0; i < s.links.size(); ++i) {
        nlohmann::json l = to_json(s.links[i]);
        l["to"] = o.to[i];
        links.push_back(l);
    }
    const nlohmann::json out = {{"received", s.received}, {"forwarded", s.forwarded}, {"send_errors", s.send_errors},
                                {"held_back", relay.pending()}, {"held_back_bytes", relay.pending_bytes()}, {"links", links}};
    std::printf("%s\n", out.dump().c_str());
    return 0;
}

}  // namespace crmap_cli
