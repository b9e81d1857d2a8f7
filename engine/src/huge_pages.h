// An allocator for large arrays read in random order (hash tables, per-point tables): blocks of at
// least 2 MiB are mapped anonymously and advised for transparent huge pages before they are first
// touched, so that random reads over tens of megabytes miss the TLB far less often and the first
// touch faults once per 2 MiB instead of once per 4 KiB (on this VM a fault and the kernel's zeroing
// cost more than the hashing they served). Smaller blocks come from operator new.
#pragma once

#include <sys/mman.h>

#include <cstddef>
#include <new>

namespace quadcloud {

template <typename T>
struct HugePageAllocator {
  using value_type = T;
  static constexpr std::size_t kHugePage = std::size_t{2} << 20;

  HugePageAllocator() = default;
  template <typename U>
  HugePageAllocator(const HugePageAllocator<U>&) {}

  static std::size_t mapped_bytes(std::size_t n) { return (n * sizeof(T) + kHugePage - 1) / kHugePage * kHugePage; }
  T* allocate(std::size_t n) {
    if (n * sizeof(T) < kHugePage) return static_cast<T*>(::operator new(n * sizeof(T)));
    const std::size_t bytes = mapped_bytes(n);
    void* p = ::mmap(nullptr, bytes, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
    if (p == MAP_FAILED) throw std::bad_alloc();
    ::madvise(p, bytes, MADV_HUGEPAGE);
    return static_cast<T*>(p);
  }
  void deallocate(T* p, std::size_t n) {
    if (n * sizeof(T) < kHugePage) {
      ::operator delete(p);
      return;
    }
    ::munmap(p, mapped_bytes(n));
  }
  template <typename U>
  bool operator==(const HugePageAllocator<U>&) const { return true; }
};

}  // namespace quadcloud
