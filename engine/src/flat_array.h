// Large per-voxel arrays without copies or small pages. Internal to the engine.
//
// A map of millions of voxels keeps several arrays indexed by slot (means, compact records, histogram
// indices) and a pool of belief records, all read at random slots. Two costs of the standard containers
// dominated voxel creation and the belief pass on the HKU keyframes: a growing std::vector copies its
// whole contents at every reallocation (and faults in fresh pages to copy into), and 4 KiB pages make
// nearly every random access a TLB miss. On Linux these buffers are anonymous mappings that ask for
// transparent huge pages (madvise(MADV_HUGEPAGE), honoured where the system allows it) and grow with
// mremap, which moves page tables, not bytes. Elsewhere (and under the sanitizers) they are plain
// malloc/realloc buffers. Either way the contents are the same: only speed differs.
#pragma once

#include <cstddef>
#include <cstring>
#include <new>
#include <type_traits>
#include <utility>

namespace crmap {
namespace detail {

/// `bytes` of zero-filled memory from the system (see above), at least 64-byte aligned; throws
/// std::bad_alloc when none is left. bytes > 0.
void* allocate_large(std::size_t bytes);
/// Grows (or shrinks) a block from allocate_large to `new_bytes`, keeping its first min(old, new)
/// bytes (the rest is unspecified); the block may move. Throws std::bad_alloc and leaves the block as it was when none is left.
void* reallocate_large(void* block, std::size_t old_bytes, std::size_t new_bytes);
/// Returns a block from allocate_large or reallocate_large.
void release_large(void* block, std::size_t bytes);

/// A contiguous array of trivially copyable T for the per-voxel caches: the std::vector operations
/// the engine uses, growing by doubling without copying its contents.
template <class T>
class FlatArray {
    static_assert(std::is_trivially_copyable<T>::value, "FlatArray holds trivially copyable values");

public:
    FlatArray() = default;
    FlatArray(const FlatArray& o) {
        if (o.size_ == 0) return;
        reserve(o.size_);
        std::memcpy(data_, o.data_, o.size_ * sizeof(T));
        size_ = o.size_;
    }
    FlatArray& operator=(const FlatArray& o) {
        if (this != &o) {
            FlatArray copy(o);
            swap(copy);
        }
        return *this;
    }
    FlatArray(FlatArray&& o) noexcept { swap(o); }
    FlatArray& operator=(FlatArray&& o) noexcept {
        swap(o);
        return *this;
    }
    ~FlatArray() {
        if (data_) release_large(data_, capacity_ * sizeof(T));
    }
    void swap(FlatArray& o) noexcept {
        std::swap(data_, o.data_);
        std::swap(size_, o.size_);
        std::swap(capacity_, o.capacity_);
    }

    std::size_t size() const { return size_; }
    std::size_t capacity() const { return capacity_; }
    /// The memory the values occupy, in whole 4 KiB pages: the capacity beyond them is address space
    /// that is never touched, so never resident.
    std::size_t used_bytes() const { return (size_ * sizeof(T) + 4095) / 4096 * 4096; }
    bool empty() const { return size_ == 0; }
    T* data() { return data_; }
    const T* data() const { return data_; }
    T& operator[](std::size_t i) { return data_[i]; }
    const T& operator[](std::size_t i) const { return data_[i]; }

    /// Room for at least `count` values; never shrinks.
    void reserve(std::size_t count) {
        if (count <= capacity_) return;
        if (count > std::size_t(-1) / sizeof(T)) throw std::bad_alloc();
        data_ = static_cast<T*>(data_ ? reallocate_large(data_, capacity_ * sizeof(T), count * sizeof(T))
                                      : allocate_large(count * sizeof(T)));
        capacity_ = count;
    }
    /// Sets the size, filling new values with `value`; grows the capacity to at least twice the old one.
    void resize(std::size_t count, const T& value = T()) {
        if (count <= size_) {
            size_ = count;
            return;
        }
        T* added = extend(count - size_);
        for (T* p = added; p != data_ + size_; ++p) *p = value;
    }
    /// Grows the size by `count` (the capacity, where it must grow, to at least twice the old one) and
    /// returns the first new value, which the caller must fill: memory the system gives is zero, but a
    /// grown block's tail is unspecified.
    T* extend(std::size_t count) {
        const std::size_t old = size_;
        if (count > std::size_t(-1) / sizeof(T) - old) throw std::bad_alloc();
        if (old + count > capacity_) reserve(old + count > 2 * capacity_ ? old + count : 2 * capacity_);
        size_ = old + count;
        return data_ + old;
    }
    void push_back(const T& value) { resize(size_ + 1, value); }
    void clear() { size_ = 0; }

private:
    T* data_ = nullptr;
    std::size_t size_ = 0;
    std::size_t capacity_ = 0;
};

}  // namespace detail
}  // namespace crmap
