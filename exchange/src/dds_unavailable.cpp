// The DDS transport when the build found no Cyclone DDS (dds.h): every link refuses with a clear error.
#include "crmap/errors.h"
#include "crmap/exchange/dds.h"

namespace crmap {
namespace exchange {

bool dds_available() { return false; }

struct DdsLink::State {};

DdsLink::DdsLink(const std::string&, std::uint32_t) {
    throw BackendError("dds: this build of crmap has no DDS transport (Cyclone DDS, cyclonedds-dev, was not found)");
}
DdsLink::~DdsLink() = default;
std::string DdsLink::type_name() const { return ""; }
void DdsLink::send(const std::vector<std::uint8_t>&) {}
std::vector<std::vector<std::uint8_t>> DdsLink::receive(int) { return {}; }

}  // namespace exchange
}  // namespace crmap
