#include "job_store.h"

#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>

namespace quadcloud::server {
namespace {

namespace fs = std::filesystem;

Status io_error(const std::string& what, const std::string& path) {
  return Status(StatusCode::kIoError, "store", what + " " + path + ": " + std::strerror(errno));
}

std::string random_hex(int digits) {
  static thread_local std::mt19937_64 rng{std::random_device{}()};
  static constexpr char kHex[] = "0123456789abcdef";
  std::string s;
  for (int i = 0; i < digits; ++i) s += kHex[rng() & 0xf];
  return s;
}

int64_t tree_bytes(const std::string& root) {
  int64_t total = 0;
  std::error_code ec;
  for (auto it = fs::recursive_directory_iterator(root, ec); !ec && it != fs::recursive_directory_iterator();
       it.increment(ec)) {
    std::error_code size_ec;
    if (it->is_regular_file(size_ec)) {
      const auto n = it->file_size(size_ec);
      if (!size_ec) total += static_cast<int64_t>(n);
    }
  }
  return total;
}

int64_t file_bytes(const std::string& path) {
  struct stat st {};
  return ::stat(path.c_str(), &st) == 0 && S_ISREG(st.st_mode) ? static_cast<int64_t>(st.st_size) : 0;
}


}  // namespace

bool is_no_space(const Status& status) {
  const std::string& m = status.message();
  return m.find(std::strerror(ENOSPC)) != std::string::npos || m.find(std::strerror(EDQUOT)) != std::string::npos ||
         m.find("--max-store-bytes") != std::string::npos;
}

Status fsync_path(const std::string& path) {
  int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) return io_error("open", path);
  int rc = ::fsync(fd);
  ::close(fd);
  if (rc != 0) return io_error("fsync", path);
  return Status::ok();
}

Status write_file_durably(const std::string& path, std::string_view bytes) {
  const std::string tmp = path + ".tmp-" + random_hex(8);
  int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) return io_error("create", tmp);
  const char* p = bytes.data();
  size_t left = bytes.size();
  while (left > 0) {
    ssize_t n = ::write(fd, p, left);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      if (n == 0) errno = ENOSPC;
      Status s = io_error("write", tmp);
      ::close(fd);
      ::unlink(tmp.c_str());
      return s;
    }
    p += n;
    left -= static_cast<size_t>(n);
  }
  if (::fsync(fd) != 0) {
    Status s = io_error("fsync", tmp);
    ::close(fd);
    ::unlink(tmp.c_str());
    return s;
  }
  ::close(fd);
  if (::rename(tmp.c_str(), path.c_str()) != 0) {
    Status s = io_error("rename", tmp);
    ::unlink(tmp.c_str());
    return s;
  }
  return fsync_path(fs::path(path).parent_path().string());
}

JobFiles::JobFiles(const std::string& root, int64_t max_bytes)
    : jobs_dir_(root + "/jobs"), tmp_dir_(root + "/tmp"), max_bytes_(max_bytes) {}

std::string JobFiles::new_spool_path() { return tmp_dir_ + "/upload-" + random_hex(16); }
std::string JobFiles::job_dir(const std::string& id) const { return jobs_dir_ + "/" + id; }
std::string JobFiles::input_path(const std::string& id) const { return job_dir(id) + "/input"; }
std::string JobFiles::diagnostics_path(const std::string& id) const { return job_dir(id) + "/diagnostics.json"; }
std::string JobFiles::cache_path(const std::string& id, std::string_view name) const {
  return job_dir(id) + "/cache/" + std::string(name);
}
std::string JobFiles::result_path(const std::string& id, std::string_view kind, proto::MeshFormat format) const {
  const std::string name = std::string(kind) + "." + std::string(proto::mesh_format_extension(format));
  return format == proto::MeshFormat::kPly ? job_dir(id) + "/" + name : job_dir(id) + "/cache/" + name;
}

int64_t JobFiles::remove_counted(const std::string& path) {
  const int64_t n = tree_bytes(path) + file_bytes(path);
  std::error_code ec;
  fs::remove_all(path, ec);
  if (!ec) used_ -= n;
  return ec ? 0 : n;
}

Status JobFiles::remove_input(const std::string& id) {
  remove_counted(input_path(id));
  return Status::ok();
}

Status JobFiles::remove_results(const std::string& id) {
  for (const char* kind : {"quads", "triangles"}) remove_counted(result_path(id, kind, proto::MeshFormat::kPly));
  remove_counted(job_dir(id) + "/cache");
  remove_counted(diagnostics_path(id));
  return Status::ok();
}

Status JobFiles::remove(const std::string& id) {
  const int64_t n = tree_bytes(job_dir(id));
  std::error_code ec;
  fs::remove_all(job_dir(id), ec);
  if (ec) return Status(StatusCode::kIoError, "store", "remove " + job_dir(id) + ": " + ec.message());
  used_ -= n;
  return fsync_path(jobs_dir_);
}

bool JobFiles::try_charge(int64_t bytes) {
  int64_t now = used_.load();
  for (;;) {
    if (max_bytes_ > 0 && bytes > 0 && now + bytes > max_bytes_) return false;
    if (used_.compare_exchange_weak(now, now + bytes)) return true;
  }
}

void JobFiles::account_file(const std::string& path) { used_ += file_bytes(path); }

Status JobFiles::publish(const std::string& id, const std::string& spooled_input,
                         const std::function<Status(const std::string& staging)>& fill) {
  const std::string staging = jobs_dir_ + "/.new-" + id;
  std::error_code ec;
  fs::create_directory(staging, ec);
  if (ec) return Status(StatusCode::kIoError, "store", "create " + staging + ": " + ec.message());
  auto fail = [&](Status s) {
    fs::remove_all(staging, ec);
    return s;
  };
  if (::rename(spooled_input.c_str(), (staging + "/input").c_str()) != 0) return fail(io_error("rename", spooled_input));
  if (Status s = fill(staging); !s.is_ok()) return fail(s);
  if (::rename(staging.c_str(), job_dir(id).c_str()) != 0) return fail(io_error("rename", staging));
  return fsync_path(jobs_dir_);
}

void JobFiles::recount() { used_ = tree_bytes(jobs_dir_) + tree_bytes(tmp_dir_); }

LocalJobStore::LocalJobStore(std::string data_dir, int64_t max_bytes)
    : JobFiles(data_dir, max_bytes), data_dir_(std::move(data_dir)) {}

LocalJobStore::~LocalJobStore() {
  if (lock_fd_ >= 0) ::close(lock_fd_);  // releases the flock
}

Status LocalJobStore::init() {
  std::error_code ec;
  fs::create_directories(data_dir_, ec);
  if (ec) return Status(StatusCode::kIoError, "store", "create " + data_dir_ + ": " + ec.message());
  // One server per data directory: a second one would wipe the first one's spool and run its jobs.
  const std::string lock_path = data_dir_ + "/.lock";
  lock_fd_ = ::open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (lock_fd_ < 0) return io_error("open", lock_path);
  if (::flock(lock_fd_, LOCK_EX | LOCK_NB) != 0) {
    const bool held = errno == EWOULDBLOCK;
    Status s = held ? Status(StatusCode::kIoError, "store",
                             "the data directory " + data_dir_ +
                                 " is in use by another quadcloud-server (it holds " + lock_path +
                                 "); stop it or choose another --data-dir")
                    : io_error("flock", lock_path);
    ::close(lock_fd_);
    lock_fd_ = -1;
    return s;
  }
  const std::string pid = std::to_string(::getpid()) + "\n";
  if (::ftruncate(lock_fd_, 0) == 0) (void)!::pwrite(lock_fd_, pid.data(), pid.size(), 0);
  fs::create_directories(jobs_dir_, ec);
  if (ec) return Status(StatusCode::kIoError, "store", "create " + jobs_dir_ + ": " + ec.message());
  fs::create_directories(tmp_dir_, ec);
  if (ec) return Status(StatusCode::kIoError, "store", "create " + tmp_dir_ + ": " + ec.message());
  for (const auto& entry : fs::directory_iterator(tmp_dir_, ec)) fs::remove_all(entry.path(), ec);
  for (const auto& entry : fs::directory_iterator(jobs_dir_, ec)) {
    if (entry.path().filename().string().rfind(".new-", 0) == 0) fs::remove_all(entry.path(), ec);
  }
  recount();
  return Status::ok();
}

Status LocalJobStore::create(const proto::JobRecord& record, const std::string& spooled_input) {
  return publish(record.id, spooled_input, [&](const std::string& staging) {
    const std::string text = proto::to_json(record, false).dump(2, ' ', false, nlohmann::json::error_handler_t::replace);
    QC_RETURN_IF_ERROR(write_file_durably(staging + "/job.json", text));
    account_file(staging + "/job.json");
    return Status::ok();
  });
}

Status LocalJobStore::save(const proto::JobRecord& record) {
  const std::string path = job_dir(record.id) + "/job.json";
  const int64_t before = file_bytes(path);
  const std::string text = proto::to_json(record, false).dump(2, ' ', false, nlohmann::json::error_handler_t::replace);
  Status s = write_file_durably(path, text);
  if (s.is_ok()) used_ += static_cast<int64_t>(text.size()) - before;
  return s;
}

std::vector<proto::JobRecord> LocalJobStore::load_all(std::vector<UnreadableJob>* unreadable) {
  std::vector<proto::JobRecord> out;
  std::error_code ec;
  for (const auto& entry : fs::directory_iterator(jobs_dir_, ec)) {
    const std::string name = entry.path().filename().string();
    if (!entry.is_directory() || name.empty() || name[0] == '.') continue;
    const std::string path = entry.path().string() + "/job.json";
    std::string reason;
    std::ifstream in(path, std::ios::binary);
    if (!in) {
      reason = "job.json missing";
    } else {
      std::stringstream text;
      text << in.rdbuf();
      auto json = nlohmann::json::parse(text.str(), nullptr, false);
      auto record = proto::job_record_from_json(json);
      if (json.is_discarded()) {
        reason = "job.json is not JSON";
      } else if (!record.is_ok()) {
        reason = "job.json unreadable: " + record.status().message();
      } else if (record->id != name) {
        reason = "job.json names another job (" + record->id + ")";
      } else {
        out.push_back(std::move(record).value());
        continue;
      }
    }
    if (unreadable) {
      std::error_code time_ec;
      const auto mtime = fs::last_write_time(entry.path(), time_ec);
      int64_t ms = 0;
      if (!time_ec) {
        const auto sys = std::chrono::file_clock::to_sys(mtime);
        ms = std::chrono::duration_cast<std::chrono::milliseconds>(sys.time_since_epoch()).count();
      }
      unreadable->push_back({name, reason, ms});
    }
  }
  return out;
}

SharedJobStore::SharedJobStore(std::string store_dir, int64_t max_bytes, double stale_s)
    : JobFiles(store_dir, max_bytes), dir_(std::move(store_dir)), stale_s_(stale_s) {}

Status SharedJobStore::init() {
  std::error_code ec;
  for (const std::string& d : {dir_, jobs_dir_, tmp_dir_}) {
    fs::create_directories(d, ec);
    if (ec) return Status(StatusCode::kIoError, "store", "create " + d + ": " + ec.message());
  }
  // Leftovers of a process killed mid-upload or mid-create: only old ones (others are writing now).
  remove_stale(stale_s_);
  recount();
  return Status::ok();
}

Status SharedJobStore::create(const proto::JobRecord& record, const std::string& spooled_input) {
  return publish(record.id, spooled_input, [](const std::string& staging) { return fsync_path(staging); });
}

namespace {
double age_seconds(const fs::directory_entry& e, fs::file_time_type now) {
  std::error_code ec;
  const auto mtime = e.last_write_time(ec);
  if (ec) return 0;  // vanished meanwhile (another process removed it): not stale
  return std::chrono::duration<double>(now - mtime).count();
}
}  // namespace

std::vector<SharedJobStore::StoredJob> SharedJobStore::job_dirs() const {
  std::vector<StoredJob> out;
  const auto now = fs::file_time_type::clock::now();
  std::error_code ec;
  for (const auto& entry : fs::directory_iterator(jobs_dir_, ec)) {
    const std::string name = entry.path().filename().string();
    std::error_code t;
    if (name.empty() || name[0] == '.' || !entry.is_directory(t)) continue;
    out.push_back({name, age_seconds(entry, now)});
  }
  return out;
}

int SharedJobStore::remove_stale(double age_s) {
  const auto now = fs::file_time_type::clock::now();
  int removed = 0;
  std::error_code ec;
  auto drop = [&](const fs::directory_entry& e) {
    const int64_t n = tree_bytes(e.path().string()) + file_bytes(e.path().string());
    std::error_code rm;
    if (fs::remove_all(e.path(), rm) > 0 && !rm) {
      used_ -= n;
      ++removed;
    }
  };
  for (const auto& entry : fs::directory_iterator(tmp_dir_, ec)) {
    if (age_seconds(entry, now) > age_s) drop(entry);
  }
  for (const auto& entry : fs::directory_iterator(jobs_dir_, ec)) {
    if (entry.path().filename().string().rfind(".new-", 0) == 0 && age_seconds(entry, now) > age_s) drop(entry);
  }
  return removed;
}

}  // namespace quadcloud::server
