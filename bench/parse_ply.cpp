// `parse_ply FILE.ply [RUNS]`: the time of a parse alone, the yardstick of issue 14's goal for
// `quadcloud info` (within 3x of `cat FILE > /dev/null` plus a parse): the file mapped, its vertices
// decoded by the PLY reader (on every core, in batches) into a sink that only counts them. Prints
// one line a run; bench/run.py's tube rows report its median beside info's and cat's.
#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <limits>

#include "io/ply.h"

namespace {

class CountingSink final : public quadcloud::io::PointSink {
 public:
  quadcloud::Status begin(const quadcloud::io::CloudHeader&) override { return quadcloud::Status::ok(); }
  quadcloud::Status add(const quadcloud::io::PointBatch& batch) override {
    points += static_cast<long long>(batch.positions.size());
    if (!batch.positions.empty()) first_x += batch.positions[0].x();  // the values are used
    return quadcloud::Status::ok();
  }
  long long points = 0;
  double first_x = 0;
};

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: parse_ply FILE.ply [RUNS]\n");
    return 2;
  }
  const int runs = argc > 2 ? std::atoi(argv[2]) : 3;
  const int fd = ::open(argv[1], O_RDONLY);
  struct stat st {};
  if (fd < 0 || ::fstat(fd, &st) != 0 || st.st_size == 0) {
    std::fprintf(stderr, "parse_ply: cannot read %s\n", argv[1]);
    return 3;
  }
  const auto size = static_cast<std::size_t>(st.st_size);
  void* map = ::mmap(nullptr, size, PROT_READ, MAP_PRIVATE, fd, 0);
  if (map == MAP_FAILED) return 3;
  for (int r = 0; r < runs; ++r) {
    CountingSink sink;
    quadcloud::ReadLimits limits;
    limits.max_points = std::numeric_limits<int64_t>::max();
    const auto start = std::chrono::steady_clock::now();
    const auto status = quadcloud::io::stream_ply({static_cast<const uint8_t*>(map), size}, limits, sink);
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    if (!status.is_ok()) {
      std::fprintf(stderr, "parse_ply: %s\n", status.status().to_string().c_str());
      return 3;
    }
    std::printf("%lld points %.4f s\n", sink.points, seconds);
  }
  ::munmap(map, size);
  ::close(fd);
  return 0;
}
