#include "io/allocation_budget.h"

#include <malloc.h>

#include <cstdlib>
#include <new>

namespace quadcloud::io {
namespace {

// Constant-initialized, so touching it from operator new needs no TLS constructor.
struct BudgetState {
  bool active = false;
  bool exceeded = false;
  std::size_t limit = 0;
  std::size_t used = 0;
  std::size_t peak = 0;
};
thread_local constinit BudgetState g_budget{};

void* allocate(std::size_t size) {
  if (size == 0) size = 1;
  BudgetState& b = g_budget;
  if (b.active && (size > b.limit || b.used > b.limit - size)) {
    b.exceeded = true;
    throw std::bad_alloc();
  }
  void* p = nullptr;
  while ((p = std::malloc(size)) == nullptr) {
    std::new_handler handler = std::get_new_handler();
    if (handler == nullptr) throw std::bad_alloc();
    handler();
  }
  if (b.active) {
    b.used += malloc_usable_size(p);
    if (b.used > b.peak) b.peak = b.used;
  }
  return p;
}

void release(void* p) noexcept {
  if (p == nullptr) return;
  BudgetState& b = g_budget;
  if (b.active) {
    const std::size_t size = malloc_usable_size(p);
    b.used = size < b.used ? b.used - size : 0;
  }
  std::free(p);
}

}  // namespace

AllocationBudget::AllocationBudget(std::size_t max_bytes) : was_active_(g_budget.active) {
  // Nested budgets keep the outer one (the tighter one is not worth the bookkeeping here).
  if (!was_active_) g_budget = BudgetState{true, false, max_bytes, 0, 0};
}

AllocationBudget::~AllocationBudget() {
  if (!was_active_) g_budget.active = false;
}

bool AllocationBudget::exceeded() const { return g_budget.exceeded; }
std::size_t AllocationBudget::peak() const { return g_budget.peak; }

}  // namespace quadcloud::io

// Replacement global allocation functions ([replacement.functions]): every non-aligned form, so
// that no allocation made through a runtime's own operator new (a sanitizer's, say) is released
// here with free. Aligned forms are left to the runtime, new and delete alike.
void* operator new(std::size_t size) { return quadcloud::io::allocate(size); }
void* operator new[](std::size_t size) { return quadcloud::io::allocate(size); }
void* operator new(std::size_t size, const std::nothrow_t&) noexcept {
  try {
    return quadcloud::io::allocate(size);
  } catch (...) {
    return nullptr;
  }
}
void* operator new[](std::size_t size, const std::nothrow_t&) noexcept {
  try {
    return quadcloud::io::allocate(size);
  } catch (...) {
    return nullptr;
  }
}
void operator delete(void* p) noexcept { quadcloud::io::release(p); }
void operator delete[](void* p) noexcept { quadcloud::io::release(p); }
void operator delete(void* p, std::size_t) noexcept { quadcloud::io::release(p); }
void operator delete[](void* p, std::size_t) noexcept { quadcloud::io::release(p); }
void operator delete(void* p, const std::nothrow_t&) noexcept { quadcloud::io::release(p); }
void operator delete[](void* p, const std::nothrow_t&) noexcept { quadcloud::io::release(p); }
