#include "io/allocation_budget.h"

#include <malloc.h>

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

}  // namespace

// Throws std::bad_alloc when `size` more bytes would pass the active budget of this thread.
void check_budget(std::size_t size) {
  if (size == 0) size = 1;
  BudgetState& b = g_budget;
  if (b.active && (size > b.limit || b.used > b.limit - size)) {
    b.exceeded = true;
    throw std::bad_alloc();
  }
}

bool fits_budget(std::size_t size) noexcept {
  try {
    check_budget(size);
    return true;
  } catch (...) {
    return false;
  }
}

void* account(void* p) noexcept {
  BudgetState& b = g_budget;
  if (p != nullptr && b.active) {
    b.used += malloc_usable_size(p);
    if (b.used > b.peak) b.peak = b.used;
  }
  return p;
}

void* unaccount(void* p) noexcept {
  BudgetState& b = g_budget;
  if (p != nullptr && b.active) {
    const std::size_t size = malloc_usable_size(p);
    b.used = size < b.used ? b.used - size : 0;
  }
  return p;
}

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

// The wrappers of the allocation functions libdraco calls. engine/CMakeLists.txt links draco.cpp,
// this file and the static libdraco into one relocatable object with `ld -r --wrap=SYMBOL` for each
// symbol below: inside that object a call to `operator new` (_Znwm) becomes a call to
// __wrap__Znwm, and __real__Znwm is the program's ordinary operator new. Nothing outside the
// object calls these, and the program's global operator new/delete stay whatever it has (the C++
// runtime's, or a sanitizer's). The forms are those libdraco calls (and unsized delete); the
// others (aligned, nothrow delete) pass by unwrapped.
extern "C" {
void* __real__Znwm(std::size_t size);                           // operator new(size_t)
void* __real__Znam(std::size_t size);                           // operator new[](size_t)
void* __real__ZnwmRKSt9nothrow_t(std::size_t size, const std::nothrow_t&) noexcept;
void __real__ZdlPv(void* p) noexcept;                           // operator delete(void*)
void __real__ZdaPv(void* p) noexcept;
void __real__ZdlPvm(void* p, std::size_t size) noexcept;        // sized delete
void __real__ZdaPvm(void* p, std::size_t size) noexcept;

void* __wrap__Znwm(std::size_t size) {
  quadcloud::io::check_budget(size);
  return quadcloud::io::account(__real__Znwm(size));
}
void* __wrap__Znam(std::size_t size) {
  quadcloud::io::check_budget(size);
  return quadcloud::io::account(__real__Znam(size));
}
void* __wrap__ZnwmRKSt9nothrow_t(std::size_t size, const std::nothrow_t& tag) noexcept {
  if (!quadcloud::io::fits_budget(size)) return nullptr;
  return quadcloud::io::account(__real__ZnwmRKSt9nothrow_t(size, tag));
}
void __wrap__ZdlPv(void* p) noexcept { __real__ZdlPv(quadcloud::io::unaccount(p)); }
void __wrap__ZdaPv(void* p) noexcept { __real__ZdaPv(quadcloud::io::unaccount(p)); }
void __wrap__ZdlPvm(void* p, std::size_t size) noexcept { __real__ZdlPvm(quadcloud::io::unaccount(p), size); }
void __wrap__ZdaPvm(void* p, std::size_t size) noexcept { __real__ZdaPvm(quadcloud::io::unaccount(p), size); }
}
