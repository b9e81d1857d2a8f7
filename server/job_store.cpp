#include "job_store.h"

#include <fcntl.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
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

}  // namespace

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

JobStore::JobStore(std::string data_dir)
    : data_dir_(std::move(data_dir)), jobs_dir_(data_dir_ + "/jobs"), tmp_dir_(data_dir_ + "/tmp") {}

Status JobStore::init() {
  std::error_code ec;
  fs::create_directories(jobs_dir_, ec);
  if (ec) return Status(StatusCode::kIoError, "store", "create " + jobs_dir_ + ": " + ec.message());
  fs::create_directories(tmp_dir_, ec);
  if (ec) return Status(StatusCode::kIoError, "store", "create " + tmp_dir_ + ": " + ec.message());
  for (const auto& entry : fs::directory_iterator(tmp_dir_, ec)) fs::remove_all(entry.path(), ec);
  for (const auto& entry : fs::directory_iterator(jobs_dir_, ec)) {
    if (entry.path().filename().string().rfind(".new-", 0) == 0) fs::remove_all(entry.path(), ec);
  }
  return Status::ok();
}

std::string JobStore::new_spool_path() { return tmp_dir_ + "/upload-" + random_hex(16); }

std::string JobStore::job_dir(const std::string& id) const { return jobs_dir_ + "/" + id; }
std::string JobStore::input_path(const std::string& id) const { return job_dir(id) + "/input"; }
std::string JobStore::diagnostics_path(const std::string& id) const { return job_dir(id) + "/diagnostics.json"; }
std::string JobStore::result_path(const std::string& id, std::string_view kind, proto::MeshFormat format) const {
  return job_dir(id) + "/" + std::string(kind) + "." + std::string(proto::mesh_format_extension(format));
}

Status JobStore::create(const proto::JobRecord& record, const std::string& spooled_input) {
  const std::string staging = jobs_dir_ + "/.new-" + record.id;
  const std::string final_dir = job_dir(record.id);
  std::error_code ec;
  fs::create_directory(staging, ec);
  if (ec) return Status(StatusCode::kIoError, "store", "create " + staging + ": " + ec.message());
  auto fail = [&](Status s) {
    fs::remove_all(staging, ec);
    return s;
  };
  QC_RETURN_IF_ERROR(fsync_path(spooled_input));
  if (::rename(spooled_input.c_str(), (staging + "/input").c_str()) != 0) {
    return fail(io_error("rename", spooled_input));
  }
  Status s = write_file_durably(staging + "/job.json", proto::to_json(record, false).dump(2));
  if (!s.is_ok()) return fail(s);
  if (::rename(staging.c_str(), final_dir.c_str()) != 0) return fail(io_error("rename", staging));
  return fsync_path(jobs_dir_);
}

Status JobStore::save(const proto::JobRecord& record) {
  return write_file_durably(job_dir(record.id) + "/job.json", proto::to_json(record, false).dump(2));
}

std::vector<proto::JobRecord> JobStore::load_all(std::vector<std::string>* problems) {
  std::vector<proto::JobRecord> out;
  std::error_code ec;
  for (const auto& entry : fs::directory_iterator(jobs_dir_, ec)) {
    const std::string name = entry.path().filename().string();
    if (!entry.is_directory() || name.empty() || name[0] == '.') continue;
    const std::string path = entry.path().string() + "/job.json";
    std::ifstream in(path, std::ios::binary);
    std::stringstream text;
    text << in.rdbuf();
    auto json = nlohmann::json::parse(text.str(), nullptr, false);
    auto record = proto::job_record_from_json(json);
    if (!record.is_ok() || record->id != name) {
      if (problems) problems->push_back(path + ": " + (record.is_ok() ? "id mismatch" : record.status().to_string()));
      continue;
    }
    out.push_back(std::move(record).value());
  }
  return out;
}

Status JobStore::remove_results(const std::string& id) {
  std::error_code ec;
  for (const char* kind : {"quads", "triangles"}) {
    for (auto f : {proto::MeshFormat::kPly, proto::MeshFormat::kObj, proto::MeshFormat::kDraco}) {
      fs::remove(result_path(id, kind, f), ec);
    }
  }
  fs::remove(diagnostics_path(id), ec);
  return Status::ok();
}

Status JobStore::remove(const std::string& id) {
  std::error_code ec;
  fs::remove_all(job_dir(id), ec);
  if (ec) return Status(StatusCode::kIoError, "store", "remove " + job_dir(id) + ": " + ec.message());
  return fsync_path(jobs_dir_);
}

}  // namespace quadcloud::server
