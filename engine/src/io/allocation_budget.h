// A per-thread cap on heap allocation, for running third-party decoders (libdraco) on hostile bytes.
//
// libdraco sizes buffers from counts it reads and never fails an allocation gracefully. While an
// AllocationBudget is alive on a thread, `operator new` on that thread throws std::bad_alloc once the
// bytes it holds (allocated minus freed, by malloc_usable_size) would pass the cap; callers catch it
// and report kTooLarge. Outside a budget `operator new` is plain malloc. The replacement global
// operator new/delete live in allocation_budget.cpp, linked into every program that links
// quadcloud_io.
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

}  // namespace quadcloud::io
