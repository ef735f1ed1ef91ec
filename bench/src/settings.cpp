#include "crmap/bench/settings.h"

#include <cmath>
#include <cstdint>

#include "crmap/errors.h"

namespace crmap {
namespace bench {

namespace {

// Every key the user gives must exist among the defaults, at any depth, with the same kind of value: an
// object where the default is an object (its keys checked in turn), never null (merge_patch would
// delete the setting). `where` is the dotted path of `user` ("" at the top).
void check_keys(const nlohmann::json& defaults, const nlohmann::json& user, const std::string& where, const std::string& file) {
    for (auto it = user.begin(); it != user.end(); ++it) {
        const std::string key = where.empty() ? it.key() : where + "." + it.key();
        if (!defaults.contains(it.key())) throw FormatError(file + ": unknown setting '" + key + "'");
        const nlohmann::json& d = defaults.at(it.key());
        if (it->is_null()) throw FormatError(file + ": setting '" + key + "' is null");
        if (d.is_object()) {
            if (!it->is_object()) throw FormatError(file + ": setting '" + key + "' must be an object of settings");
            check_keys(d, *it, key, file);
        }
    }
}

const nlohmann::json& setting(const nlohmann::json& j, const char* section, const char* key) { return (section ? j.at(section) : j).at(key); }

std::string key_name(const char* section, const char* key) { return section ? std::string(section) + "." + key : std::string(key); }

}  // namespace

nlohmann::json merge_settings(nlohmann::json defaults, const std::string& text, const std::string& file) {
    nlohmann::json user;
    try {
        user = nlohmann::json::parse(text);
    } catch (const nlohmann::json::parse_error& e) {
        throw FormatError(file + ": " + e.what());
    }
    if (!user.is_object()) throw FormatError(file + ": the config must be a JSON object");
    check_keys(defaults, user, "", file);
    defaults.merge_patch(user);
    return defaults;
}

double setting_number(const nlohmann::json& j, const char* section, const char* key) {
    const nlohmann::json& v = setting(j, section, key);
    if (!v.is_number()) throw ConfigError("config: '" + key_name(section, key) + "' must be a number, got " + v.dump());
    return v.get<double>();
}

int setting_integer(const nlohmann::json& j, const char* section, const char* key, int lo, int hi) {
    const nlohmann::json& v = setting(j, section, key);
    bool ok = false;
    std::int64_t n = 0;
    if (v.is_number_unsigned()) {  // compared as 64 bits, so a large value cannot wrap into range
        const auto u = v.get<std::uint64_t>();
        ok = hi >= 0 && u <= std::uint64_t(hi);
        n = ok ? std::int64_t(u) : 0;
    } else if (v.is_number_integer()) {
        n = v.get<std::int64_t>();
        ok = true;
    } else if (v.is_number_float()) {  // 3.0 or 1e2 are integers; 2.5 is not
        const double d = v.get<double>();
        ok = std::isfinite(d) && d == std::floor(d) && d >= double(lo) && d <= double(hi);
        n = ok ? std::int64_t(d) : 0;
    }
    if (!ok || n < lo || n > hi)
        throw ConfigError("config: '" + key_name(section, key) + "' must be an integer in [" + std::to_string(lo) + ", " +
                                 std::to_string(hi) + "], got " + v.dump());
    return int(n);
}

bool setting_boolean(const nlohmann::json& j, const char* section, const char* key) {
    const nlohmann::json& v = setting(j, section, key);
    if (!v.is_boolean()) throw ConfigError("config: '" + key_name(section, key) + "' must be true or false, got " + v.dump());
    return v.get<bool>();
}

std::string setting_text(const nlohmann::json& j, const char* section, const char* key) {
    const nlohmann::json& v = setting(j, section, key);
    if (!v.is_string()) throw ConfigError("config: '" + key_name(section, key) + "' must be a string, got " + v.dump());
    return v.get<std::string>();
}


}  // namespace bench
}  // namespace crmap
