// A structural check of the OpenVDB part of a map file, made before OpenVDB's reader sees it (never installed).
#pragma once

#include <cstdint>
#include <string>

namespace crmap {
namespace detail {

/// Walks the first `length` bytes of the open file `fd` as OpenVDB 10's reader reads a map file
/// (io::File::open, getMetadata, readGrid of float grids) and throws FormatError("load PATH: ...") at the
/// first field that reader would take on trust: a string, metadata value, count, stream offset or
/// compressed chunk whose declared size the bytes present cannot hold; a structure it would read
/// differently from this walk (metadata of a type the walk does not know, a grid that is not a float
/// 5-4-3 tree or is stored as half floats, a transform other than the uniform scale crmap writes, tree
/// nodes out of order or misaligned); or tree-node values that do not decompress to exactly the node's
/// values. OpenVDB 10.0.1 allocates (and zero-fills) what a stream declares and leaks the node it is
/// reading when a stream error interrupts its topology, so a file that passes this walk is one whose
/// reading allocates in proportion to its bytes and cannot fail inside that reader's topology. Leaf
/// values are checked by their chunk headers only (OpenVDB decompresses them into buffers of the
/// leaf's size and throws on a corrupt one). Reads the file in windows of 1 MiB; allocates at most a
/// tree node's values besides.
void check_vdb_structure(int fd, std::uint64_t length, const std::string& path);

}  // namespace detail
}  // namespace crmap
