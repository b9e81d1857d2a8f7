// main() of the engine's test programs: gtest's, with the process policy the quadcloud programs set
// (quadcloud/engine/library_threads.h), so that tests run under `ctest -j` do not each spin BLAS threads.
#include <gtest/gtest.h>

#include "quadcloud/engine/library_threads.h"

int main(int argc, char** argv) {
  quadcloud::limit_library_threads();
  ::testing::InitGoogleTest(&argc, argv);
  return RUN_ALL_TESTS();
}
