// stream_point_cloud_file(): a memory-mapped file through a reader that streams (PLY, LAS, PCD, PTX, E57) or a whole-file
// reader, into a ReducingSink. The pages behind what was read are dropped as the read goes on, so
// the map adds little to the resident memory.
#include "quadcloud/engine/stream.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <exception>
#include <new>
#include <span>

#include "io/e57.h"
#include "io/las.h"
#include "io/open_file.h"
#include "io/pcd.h"
#include "io/ply.h"
#include "io/ptx.h"
#include "io/reducing_sink.h"
#include "io/summary_sink.h"
#include "io/stream_bytes.h"
#include "io/text.h"

namespace quadcloud {
namespace {

constexpr const char* kStage = "io";
constexpr std::size_t kReleaseBytes = std::size_t{32} << 20;  // pages dropped in runs of this

// A read-only private map of a whole file.
class MappedFile {
 public:
  static StatusOr<MappedFile> open(const std::string& path) {
    QC_ASSIGN_OR_RETURN(const io::OpenFile file, io::open_regular_file(path, kStage));
    const int fd = file.fd;
    MappedFile m;
    m.size_ = file.size;
    if (m.size_ > 0) {
      void* p = ::mmap(nullptr, m.size_, PROT_READ, MAP_PRIVATE, fd, 0);
      if (p == MAP_FAILED) {
        const int err = errno;
        ::close(fd);
        return Status(StatusCode::kIoError, kStage, "cannot map " + path + ": " + std::strerror(err));
      }
      m.data_ = static_cast<uint8_t*>(p);
      ::madvise(p, m.size_, MADV_SEQUENTIAL);
    }
    ::close(fd);
    return m;
  }
  MappedFile() = default;
  MappedFile(MappedFile&& o) noexcept : data_(o.data_), size_(o.size_) { o.data_ = nullptr; }
  MappedFile& operator=(MappedFile&&) = delete;
  ~MappedFile() {
    if (data_ != nullptr) ::munmap(data_, size_);
  }
  std::span<const uint8_t> bytes() const { return {data_, size_}; }
  // Drop the resident pages before `offset` (they are read again from the file if touched).
  void release_before(std::size_t offset) {
    const std::size_t page = static_cast<std::size_t>(::sysconf(_SC_PAGESIZE));
    const std::size_t end = std::min(offset, size_) / page * page;
    if (data_ == nullptr || end < released_ + kReleaseBytes) return;
    ::madvise(data_ + released_, end - released_, MADV_DONTNEED);
    released_ = end;
  }

 private:
  uint8_t* data_ = nullptr;
  std::size_t size_ = 0;
  std::size_t released_ = 0;
};

// A whole cloud into the sink, in batches.
Status feed(const PointCloud& cloud, io::PointSink& sink) {
  io::CloudHeader header;
  header.declared_points = static_cast<int64_t>(cloud.size());
  header.has_normals = cloud.has_normals();
  header.has_colors = cloud.has_colors();
  QC_RETURN_IF_ERROR(sink.begin(header));
  constexpr std::size_t kBatch = std::size_t{1} << 16;
  for (std::size_t first = 0; first < cloud.size(); first += kBatch) {
    const std::size_t count = std::min(kBatch, cloud.size() - first);
    io::PointBatch batch;
    batch.positions = std::span<const Vec3>(cloud.positions.data() + first, count);
    if (cloud.has_normals()) batch.normals = std::span<const Vec3>(cloud.normals.data() + first, count);
    QC_RETURN_IF_ERROR(sink.add(batch));
  }
  return Status::ok();
}

// The formats whose readers stream into any sink (the scanners' readers pose their scans on the
// way); the others are read whole.
bool streams(FileFormat format) {
  return format == FileFormat::kPly || format == FileFormat::kLas || format == FileFormat::kPcd ||
         format == FileFormat::kPtx || format == FileFormat::kE57;
}

// One pass of a streaming reader over `bytes` into `sink`; the faces it counted. `on_offset`, if
// set, hears how far the reader is (the PLY reader as it goes, the others at the end).
StatusOr<int64_t> stream_into(std::span<const uint8_t> bytes, FileFormat format, const ReadLimits& limits,
                              io::PointSink& sink, const std::function<Status(std::size_t)>& on_offset = {}) {
  if (format == FileFormat::kPly) {
    return io::stream_ply(bytes, limits, sink,
                          [&](std::size_t offset) { return on_offset ? on_offset(offset) : Status::ok(); });
  }
  const auto reader = format == FileFormat::kLas   ? io::read_las
                      : format == FileFormat::kPcd ? io::read_pcd
                      : format == FileFormat::kPtx ? io::read_ptx
                                                   : io::read_e57;
  QC_RETURN_IF_ERROR(reader(bytes, limits, sink));
  if (on_offset) QC_RETURN_IF_ERROR(on_offset(bytes.size()));
  return int64_t{0};
}

StatusOr<StreamedCloud> reduce(std::span<const uint8_t> bytes, FileFormat format, const StreamOptions& options,
                                const std::function<Status(std::size_t)>& on_offset) {
  const int64_t total = static_cast<int64_t>(bytes.size());
  if (format == FileFormat::kUnknown) {
    format = sniff_format(bytes.subspan(0, std::min<std::size_t>(bytes.size(), kSniffBytes)));
  }
  io::ReduceOptions reduce;
  reduce.max_points = options.max_points;
  reduce.min_cell = options.min_cell;
  reduce.probes = options.probes;
  reduce.seed = options.seed;
  io::ReducingSink sink(reduce);
  StreamedCloud out;
  out.format = format;
  if (streams(format)) {
    ReadLimits limits = options.limits;
    limits.max_points = std::numeric_limits<int64_t>::max();
    QC_ASSIGN_OR_RETURN(out.faces_in_file, stream_into(bytes, format, limits, sink, on_offset));
    out.has_colors = sink.header().has_colors;
  } else {
    QC_ASSIGN_OR_RETURN(LoadedCloud loaded, read_point_cloud(bytes, format, options.limits));
    if (on_offset) QC_RETURN_IF_ERROR(on_offset(static_cast<std::size_t>(total)));
    out.faces_in_file = loaded.faces_in_file;
    out.has_colors = loaded.cloud.has_colors();
    loaded.cloud.colors.clear();
    QC_RETURN_IF_ERROR(feed(loaded.cloud, sink));
  }
  out.cloud = sink.take();
  out.cell = sink.cell();
  out.summary.probes = sink.take_probes();
  out.summary.box = sink.box();
  out.summary.points = sink.points_read();
  out.cleaning.points_in = sink.points_read();
  out.cleaning.non_finite_dropped = sink.non_finite();
  out.cleaning.points_out = static_cast<int64_t>(out.cloud.size());
  out.cleaning.duplicates_merged = out.cleaning.points_in - out.cleaning.non_finite_dropped - out.cleaning.points_out;
  return out;
}

StatusOr<StreamedCloud> stream(const std::string& path, const StreamOptions& options,
                               const std::function<Status(int64_t, int64_t)>& progress) {
  QC_ASSIGN_OR_RETURN(MappedFile file, MappedFile::open(path));
  const std::span<const uint8_t> bytes = file.bytes();
  FileFormat format = sniff_format(bytes.subspan(0, std::min<std::size_t>(bytes.size(), kSniffBytes)));
  if (format == FileFormat::kUnknown) format = format_from_extension(path);
  const int64_t total = static_cast<int64_t>(bytes.size());
  return reduce(bytes, format, options, [&](std::size_t offset) {
    file.release_before(offset);
    return progress ? progress(static_cast<int64_t>(offset), total) : Status::ok();
  });
}

}  // namespace

namespace io {

StatusOr<StreamedCloud> stream_point_cloud_bytes(std::span<const uint8_t> bytes, FileFormat format,
                                                 const StreamOptions& options) {
  try {
    return reduce(bytes, format, options, {});
  } catch (const std::bad_alloc&) {
    return Status(StatusCode::kTooLarge, kStage, "not enough memory for this input");
  } catch (const std::exception& e) {
    return Status(StatusCode::kInternal, kStage, std::string("unexpected error: ") + e.what());
  }
}

}  // namespace io

StatusOr<StreamedCloud> stream_point_cloud_file(const std::string& path, const StreamOptions& options,
                                                const std::function<Status(int64_t, int64_t)>& progress) {
  try {
    return stream(path, options, progress);
  } catch (const std::bad_alloc&) {
    return Status(StatusCode::kTooLarge, kStage, "not enough memory for this input");
  } catch (const std::exception& e) {
    return Status(StatusCode::kInternal, kStage, std::string("unexpected error: ") + e.what());
  }
}

namespace {

// The whole-file path's report, for the formats that do not stream.
CloudSummary summary_of(const LoadedCloud& l) {
  CloudSummary out;
  out.format = l.format;
  out.scans = l.scans;
  out.normals = l.cloud.has_normals();
  out.colors = l.cloud.has_colors();
  out.intensities = l.has_intensity;
  out.box = bounding_box(l.cloud.positions);
  out.faces_in_file = l.faces_in_file;
  out.cleaning = l.cleaning;
  return out;
}

StatusOr<CloudSummary> summarize(const std::string& path, const ReadLimits& limits) {
  if (io::ends_with_nocase(path, ".conf")) {
    QC_ASSIGN_OR_RETURN(LoadedCloud loaded, read_point_cloud_file(path, limits));
    return summary_of(loaded);
  }
  QC_ASSIGN_OR_RETURN(MappedFile file, MappedFile::open(path));
  const std::span<const uint8_t> bytes = file.bytes();
  FileFormat format = sniff_format(bytes.subspan(0, std::min<std::size_t>(bytes.size(), kSniffBytes)));
  if (format == FileFormat::kUnknown) format = format_from_extension(path);
  if (!streams(format)) {
    QC_ASSIGN_OR_RETURN(LoadedCloud loaded, read_point_cloud(bytes, format, limits));
    return summary_of(loaded);
  }
  io::SummarySink sink;
  QC_ASSIGN_OR_RETURN(const int64_t faces, stream_into(bytes, format, limits, sink));
  CloudSummary out;
  out.format = format;
  out.streamed = true;
  out.scans = sink.header().scans;
  out.faces_in_file = faces;
  out.box = sink.box();
  out.cleaning.points_in = sink.points();
  out.cleaning.non_finite_dropped = sink.non_finite();
  std::vector<uint64_t> repeated = sink.repeated_hashes();
  if (!repeated.empty()) {
    io::RepeatSink repeats(std::move(repeated));
    QC_RETURN_IF_ERROR(stream_into(bytes, format, limits, repeats).status());
    out.cleaning.duplicates_merged = repeats.duplicates();
  }
  out.cleaning.points_out = out.cleaning.points_in - out.cleaning.non_finite_dropped - out.cleaning.duplicates_merged;
  // As the whole-file read reports them: attributes of a cloud with points left.
  out.normals = sink.normals() && out.cleaning.points_out > 0;
  out.colors = sink.colors() && out.cleaning.points_out > 0;
  out.intensities = sink.intensities();
  return out;
}

}  // namespace

StatusOr<CloudSummary> summarize_point_cloud_file(const std::string& path, const ReadLimits& limits) {
  try {
    return summarize(path, limits);
  } catch (const std::bad_alloc&) {
    return Status(StatusCode::kTooLarge, kStage, "not enough memory for this input");
  } catch (const std::exception& e) {
    return Status(StatusCode::kInternal, kStage, std::string("unexpected error: ") + e.what());
  }
}

StreamOptions stream_options_for(const QuadrangulateOptions& options, int64_t max_kept) {
  // About 64 points per quad keep 8 points per quad edge.
  StreamOptions out;
  out.max_points = max_kept > 0 ? max_kept
                                : std::clamp<int64_t>(int64_t{64} * std::max(options.target_faces, 1), 1'000'000, 8'000'000);
  if (options.target_edge_length > 0) {
    out.min_cell = options.target_edge_length / 8;
    if (max_kept <= 0) out.max_points = 8'000'000;
  }
  return out;
}

bool should_stream(const std::string& path, const StreamOptions& options) {
  StatusOr<int64_t> estimate = estimate_point_count(path);
  return estimate.is_ok() && *estimate > options.max_points;
}

StatusOr<int64_t> estimate_point_count(const std::string& path) {
  QC_ASSIGN_OR_RETURN(MappedFile file, MappedFile::open(path));
  const std::span<const uint8_t> bytes = file.bytes();
  if (sniff_format(bytes.subspan(0, std::min<std::size_t>(bytes.size(), 16))) == FileFormat::kPly) {
    // The header only: a sink that stops at begin().
    class Stop final : public io::PointSink {
     public:
      Status begin(const io::CloudHeader& header) override {
        declared = header.declared_points;
        return Status(StatusCode::kCancelled, "estimate", "header read");
      }
      Status add(const io::PointBatch&) override { return Status::ok(); }
      int64_t declared = -1;
    } stop;
    ReadLimits limits;
    limits.max_points = std::numeric_limits<int64_t>::max();
    (void)io::stream_ply(bytes, limits, stop);
    if (stop.declared >= 0) return stop.declared;
  }
  return static_cast<int64_t>(bytes.size() / 12);
}

}  // namespace quadcloud
