// Settings files: defaults as a JSON object, a user's file merged over them with every key checked, and
// typed reads that name the setting in their errors (`crmap map --config`).
#pragma once

#include <string>

#include <nlohmann/json.hpp>

namespace crmap {
namespace bench {

/// `defaults` with the JSON object `text` (the contents of `file`, named in errors) merged over it. Every
/// key of the file must exist among the defaults, at any depth, with the same kind of value: an object
/// where the default is an object, never null (merging would delete the setting). Throws FormatError
/// naming the file and the dotted key.
nlohmann::json merge_settings(nlohmann::json defaults, const std::string& text, const std::string& file);

/// Typed reads of settings[section][key] (section nullptr: a top-level key), named by the full key in
/// their ConfigErrors. JSON has one number type: a number is any JSON number (never true/false); an
/// integer is a number with no fractional part inside [lo, hi] (2.5 and 1e10 are errors, not 2 and INT_MIN).
double setting_number(const nlohmann::json& settings, const char* section, const char* key);
int setting_integer(const nlohmann::json& settings, const char* section, const char* key, int lo, int hi);
bool setting_boolean(const nlohmann::json& settings, const char* section, const char* key);
std::string setting_text(const nlohmann::json& settings, const char* section, const char* key);

}  // namespace bench
}  // namespace crmap
