// Typed errors of the crmap library. The library never prints or exits: it throws one of these, with
// a message that says what was wrong and where (the parameter, the file and byte offset, the backend).
#pragma once

#include <stdexcept>
#include <string>

namespace crmap {

/// Base of every error crmap throws on purpose.
class Error : public std::runtime_error {
public:
    using std::runtime_error::runtime_error;
};

/// An argument or option is invalid (a NaN pose, a voxel size of 0, an array of the wrong shape).
/// Nothing was changed.
class ConfigError : public Error {
public:
    using Error::Error;
};

/// A file could not be opened, read, written or renamed.
class IoError : public Error {
public:
    using Error::Error;
};

/// A file or packet does not follow its format (truncated, corrupt, foreign or of another version).
class FormatError : public Error {
public:
    using Error::Error;
};

/// The map's voxel budget (MapOptions::max_voxels) would be exceeded; nothing was changed.
class CapacityError : public Error {
public:
    using Error::Error;
};

/// A compute backend is unavailable or failed.
class BackendError : public Error {
public:
    using Error::Error;
};

}  // namespace crmap
