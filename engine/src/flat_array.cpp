#include "flat_array.h"

#include <cstdint>
#include <cstdlib>

// The sanitizers take the malloc path: they do not follow mremap (ThreadSanitizer keeps the old
// range's history and reports the next mapping there as a race), and realloc lets AddressSanitizer catch
// a pointer kept across a growth.
#if defined(__linux__) && !defined(__SANITIZE_THREAD__) && !defined(__SANITIZE_ADDRESS__)
#define CRMAP_LARGE_BY_MMAP 1
#include <sys/mman.h>
#endif

namespace crmap {
namespace detail {

#if defined(CRMAP_LARGE_BY_MMAP)

namespace {

// Blocks from 4 MiB up ask for transparent huge pages; smaller ones (the many small maps of a test
// run, a teammate's delta) stay on 4 KiB pages, whose residency follows what is touched more finely.
constexpr std::size_t kHugePageFrom = std::size_t(4) << 20;
constexpr std::size_t kHugePage = std::size_t(2) << 20;

// A huge page maps only a 2 MiB range that starts on a 2 MiB boundary, and a block moved to another
// offset within 2 MiB has its huge pages split into small ones. The kernel places neither new mappings
// nor moved ones on such a boundary unless their length is a multiple of 2 MiB (and older kernels, a
// Jetson's among them, never do), so large blocks are mapped whole 2 MiB ranges long, at an aligned
// address: an array grown by doubling then keeps its huge pages, where before most of its pages ended
// up small (measured on the HKU keyframes: 16 of 265 MiB of compact records on huge pages).
bool huge(std::size_t bytes) { return bytes >= kHugePageFrom; }

// The length mapped for a block of `bytes`; throws std::bad_alloc where rounding up would overflow.
std::size_t mapped_length(std::size_t bytes) {
    if (!huge(bytes)) return bytes;
    if (bytes > std::size_t(-1) - 2 * kHugePage) throw std::bad_alloc();
    return (bytes + kHugePage - 1) / kHugePage * kHugePage;
}

// An unused, zero-filled range of `length` bytes (a multiple of kHugePage) at a 2 MiB boundary: a longer
// mapping with its ends cut off.
void* map_aligned(std::size_t length) {
    void* p = mmap(nullptr, length + kHugePage, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
    if (p == MAP_FAILED) throw std::bad_alloc();
    const auto begin = reinterpret_cast<std::uintptr_t>(p);
    const std::uintptr_t aligned = (begin + kHugePage - 1) & ~std::uintptr_t(kHugePage - 1);
    if (aligned > begin) (void)munmap(p, aligned - begin);
    if (begin + kHugePage > aligned) (void)munmap(reinterpret_cast<void*>(aligned + length), begin + kHugePage - aligned);
    return reinterpret_cast<void*>(aligned);
}

void advise(void* block, std::size_t bytes) {
#if defined(MADV_HUGEPAGE)
    if (huge(bytes)) (void)madvise(block, mapped_length(bytes), MADV_HUGEPAGE);  // a hint: refusal changes nothing
#else
    (void)block;
    (void)bytes;
#endif
}

}  // namespace

void* allocate_large(std::size_t bytes) {
    void* p = nullptr;
    if (huge(bytes)) {
        p = map_aligned(mapped_length(bytes));
    } else {
        p = mmap(nullptr, bytes, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
        if (p == MAP_FAILED) throw std::bad_alloc();
    }
    advise(p, bytes);
    return p;
}

void* reallocate_large(void* block, std::size_t old_bytes, std::size_t new_bytes) {
    const std::size_t old_length = mapped_length(old_bytes), new_length = mapped_length(new_bytes);
    if (new_length == old_length) return block;
    void* p = nullptr;
    if (huge(new_bytes) && new_length > old_length) {
        // Moved (page tables, not bytes) to a fresh aligned range, which MREMAP_FIXED replaces. When the
        // move fails the block stays where it was; the kernel may already have unmapped the range, and
        // another thread may have mapped something there since, so the range is left as it is (address
        // space only: nothing in it was touched).
        void* target = map_aligned(new_length);
        p = mremap(block, old_length, new_length, MREMAP_MAYMOVE | MREMAP_FIXED, target);
        if (p == MAP_FAILED) throw std::bad_alloc();
    } else {
        p = mremap(block, old_length, new_length, MREMAP_MAYMOVE);
        if (p == MAP_FAILED) throw std::bad_alloc();
    }
    advise(p, new_bytes);
    return p;
}

void release_large(void* block, std::size_t bytes) { (void)munmap(block, mapped_length(bytes)); }

#else

void* allocate_large(std::size_t bytes) {
    void* p = std::calloc(1, bytes);
    if (!p) throw std::bad_alloc();
    return p;
}

void* reallocate_large(void* block, std::size_t, std::size_t new_bytes) {
    void* p = std::realloc(block, new_bytes);
    if (!p) throw std::bad_alloc();
    return p;
}

void release_large(void* block, std::size_t) { std::free(block); }

#endif

}  // namespace detail
}  // namespace crmap
