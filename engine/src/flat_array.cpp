#include "flat_array.h"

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

void advise(void* block, std::size_t bytes) {
#if defined(MADV_HUGEPAGE)
    if (bytes >= kHugePageFrom) (void)madvise(block, bytes, MADV_HUGEPAGE);  // a hint: refusal changes nothing
#else
    (void)block;
    (void)bytes;
#endif
}

}  // namespace

void* allocate_large(std::size_t bytes) {
    void* p = mmap(nullptr, bytes, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
    if (p == MAP_FAILED) throw std::bad_alloc();
    advise(p, bytes);
    return p;
}

void* reallocate_large(void* block, std::size_t old_bytes, std::size_t new_bytes) {
    void* p = mremap(block, old_bytes, new_bytes, MREMAP_MAYMOVE);
    if (p == MAP_FAILED) throw std::bad_alloc();
    advise(p, new_bytes);
    return p;
}

void release_large(void* block, std::size_t bytes) { (void)munmap(block, bytes); }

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
