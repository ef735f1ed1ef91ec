// crmap exchange-relay (relay_cmd.h).
#include "relay_cmd.h"

#include <nlohmann/json.hpp>

#include <chrono>
#include <memory>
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
    ex::RelayOptions ro = o.relay;
    ro.listen = parse_endpoint(o.listen, "--listen");
    ro.forward_to.clear();
    for (const std::string& t : o.to) ro.forward_to.push_back(parse_endpoint(t, "--to"));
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

Command add_exchange_relay_command(CLI::App& app) {
    auto opt = std::make_shared<RelayCommandOptions>();
    auto& o = *opt;
    CLI::App* cmd = app.add_subcommand("exchange-relay", "Forward UDP map deltas through the faults of a radio link (tests across processes)");
    cmd->add_option("--listen", o.listen, "HOST:PORT to listen on (port 0: any free port, printed first)")->capture_default_str();
    cmd->add_option("--to", o.to, "HOST:PORT to forward to (repeatable; each with its own faults)")->required();
    cmd->add_option("--loss", o.relay.faults.loss, "Loss probability per copy")->capture_default_str();
    cmd->add_option("--burst-enter", o.relay.faults.burst_enter, "Probability per copy of entering a burst (Gilbert-Elliott)")->capture_default_str();
    cmd->add_option("--burst-exit", o.relay.faults.burst_exit, "Probability per copy of leaving a burst")->capture_default_str();
    cmd->add_option("--repeats", o.relay.faults.repeats, "Copies forwarded of each datagram")->capture_default_str()->check(kCount);
    cmd->add_option("--duplicate", o.relay.faults.duplicate, "Probability of an extra delivery")->capture_default_str();
    cmd->add_option("--max-delay", o.relay.faults.max_delay_s, "Largest random delay (s): reordering")->capture_default_str();
    cmd->add_option("--rate", o.relay.faults.rate_bytes_per_s, "Bytes per second per destination (0: unlimited)")->capture_default_str();
    cmd->add_option("--seed", o.relay.faults.seed, "Fault seed")->capture_default_str()->check(kCount);
    cmd->add_flag("--broadcast", o.relay.broadcast, "Allow broadcast destinations");
    cmd->add_option("--idle-exit", o.idle_exit_s, "Exit once idle this long after the first datagram (s; 0: never)")->capture_default_str();
    cmd->add_option("--max-time", o.max_time_s, "Exit after this long (s; 0: never)")->capture_default_str();
    cmd->add_option("--max-queue-packets", o.relay.max_queue_packets,
                          "Copies held back by delays per destination, at most (more are dropped and counted)")
        ->capture_default_str()
        ->check(kCount);
    cmd->add_option("--max-queue-bytes", o.relay.max_queue_bytes, "Bytes held back by delays per destination, at most")
        ->capture_default_str()
        ->check(kCount);
    return {cmd, [opt] { return run_exchange_relay(*opt); }};
}

}  // namespace crmap_cli
