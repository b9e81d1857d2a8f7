// A per-thread cap on the heap allocations of libdraco, for decoding hostile bytes.
//
// libdraco sizes buffers from counts it reads and never fails an allocation gracefully. While an
// AllocationBudget is alive on a thread, libdraco's `operator new` calls on that thread throw
// std::bad_alloc once the bytes they hold (allocated minus freed, by malloc_usable_size) would pass
// the cap; callers catch it and report kTooLarge. Only libdraco's code (and draco.cpp) is affected:
// engine/CMakeLists.txt links them with the static libdraco into one object whose calls to operator
// new/delete go to the wrappers in allocation_budget.cpp (`ld -r --wrap`). The program's own
// operator new/delete are never replaced, and allocations elsewhere, on this thread too, are not
// counted.
#pragma once

#include <cstddef>

namespace quadcloud::io {

class AllocationBudget {
 public:
  explicit AllocationBudget(std::size_t max_bytes);
  ~AllocationBudget();
  AllocationBudget(const AllocationBudget&) = delete;
  AllocationBudget& operator=(const AllocationBudget&) = delete;

  bool exceeded() const;      // an allocation was refused
  std::size_t peak() const;   // most bytes held at once inside the budget

 private:
  bool was_active_;
};

// For the wrappers (allocation_budget.cpp).
void check_budget(std::size_t size);       // throws std::bad_alloc past the budget
bool fits_budget(std::size_t size) noexcept;
void* account(void* p) noexcept;           // counts an allocation in the active budget; returns p
void* unaccount(void* p) noexcept;         // uncounts it before it is freed; returns p

}  // namespace quadcloud::io
