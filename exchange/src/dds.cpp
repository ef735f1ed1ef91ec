// The DDS transport (dds.h) on Cyclone DDS's C API.
#include "crmap/exchange/dds.h"

#include <dds/dds.h>

#include <chrono>
#include <thread>

#include "MapDelta.h"
#include "crmap/errors.h"

namespace crmap {
namespace exchange {

namespace {

dds_entity_t check(dds_entity_t rc, const char* what) {
    if (rc < 0) throw BackendError(std::string("dds: ") + what + " failed: " + dds_strretcode(rc));
    return rc;
}

}  // namespace

bool dds_available() { return true; }

struct DdsLink::State {
    dds_entity_t participant = 0, topic = 0, writer = 0, reader = 0;
    dds_instance_handle_t own_writer = 0;
    ~State() {
        if (participant > 0) dds_delete(participant);  // deletes its topic, writer and reader
    }
};

DdsLink::DdsLink(const std::string& ros_namespace, std::uint32_t domain_id) : s_(std::make_unique<State>()) {
    if (ros_namespace.empty()) throw ConfigError("dds: the namespace is empty");
    for (char c : ros_namespace)
        if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '/'))
            throw ConfigError("dds: namespace '" + ros_namespace + "' is not a ROS 2 name ([A-Za-z0-9_/])");
    topic_ = "rt/" + ros_namespace + "/map_delta";
    s_->participant = check(dds_create_participant(dds_domainid_t(domain_id), nullptr, nullptr), "dds_create_participant");
    dds_qos_t* qos = dds_create_qos();
    dds_qset_reliability(qos, DDS_RELIABILITY_BEST_EFFORT, 0);
    dds_qset_durability(qos, DDS_DURABILITY_VOLATILE);
    dds_qset_history(qos, DDS_HISTORY_KEEP_LAST, 256);
    const dds_data_representation_id_t xcdr1 = DDS_DATA_REPRESENTATION_XCDR1;
    dds_qset_data_representation(qos, 1, &xcdr1);
    try {
        s_->topic = check(dds_create_topic(s_->participant, &crmap_msgs_msg_dds__MapDelta__desc, topic_.c_str(), qos, nullptr),
                          "dds_create_topic");
        s_->writer = check(dds_create_writer(s_->participant, s_->topic, qos, nullptr), "dds_create_writer");
        s_->reader = check(dds_create_reader(s_->participant, s_->topic, qos, nullptr), "dds_create_reader");
        check(dds_get_instance_handle(s_->writer, &s_->own_writer), "dds_get_instance_handle");
    } catch (...) {
        dds_delete_qos(qos);
        throw;
    }
    dds_delete_qos(qos);
}

DdsLink::~DdsLink() = default;

std::string DdsLink::type_name() const {
    char name[256] = {};
    check(dds_get_type_name(s_->topic, name, sizeof name), "dds_get_type_name");
    return name;
}

void DdsLink::send(const std::vector<std::uint8_t>& packet) {
    crmap_msgs_msg_dds__MapDelta_ sample{};
    sample.data._buffer = const_cast<std::uint8_t*>(packet.data());
    sample.data._length = std::uint32_t(packet.size());
    sample.data._maximum = std::uint32_t(packet.size());
    sample.data._release = false;
    check(dds_write(s_->writer, &sample), "dds_write");
}

std::vector<std::vector<std::uint8_t>> DdsLink::receive(int timeout_ms) {
    std::vector<std::vector<std::uint8_t>> out;
    const auto until = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms);
    constexpr int kBatch = 64;
    void* samples[kBatch] = {};
    dds_sample_info_t info[kBatch];
    for (;;) {
        const dds_return_t n = dds_take(s_->reader, samples, info, kBatch, kBatch);
        if (n < 0) throw BackendError(std::string("dds: dds_take failed: ") + dds_strretcode(n));
        for (dds_return_t k = 0; k < n; ++k) {
            if (!info[k].valid_data || info[k].publication_handle == s_->own_writer) continue;
            const auto* m = static_cast<const crmap_msgs_msg_dds__MapDelta_*>(samples[k]);
            out.emplace_back(m->data._buffer, m->data._buffer + m->data._length);
        }
        if (n > 0) dds_return_loan(s_->reader, samples, n);
        if (!out.empty() || std::chrono::steady_clock::now() >= until) break;
        std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
    return out;
}

}  // namespace exchange
}  // namespace crmap
