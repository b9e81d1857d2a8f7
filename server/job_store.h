// JobStore: where jobs live (records, inputs, results), behind one seam. LocalJobStore is the
// embedded default, on local disk, nothing to install. A shared-directory or Redis-backed store
// (issue 12: records and idempotency keys in Redis, files on a shared volume) implements the same
// interface: records are whole documents written atomically, files are written by the caller under
// the paths the store hands out and published by rename, and the store accounts the bytes it holds.
//
// LocalJobStore's layout:
//   DATA_DIR/.lock                exclusive flock(2) of the running server (a second one refuses)
//   DATA_DIR/tmp/                 uploads being spooled (deleted on start)
//   DATA_DIR/jobs/<id>/job.json   the job record (proto::JobRecord JSON)
//   DATA_DIR/jobs/<id>/input      the uploaded geometry, until the job ends
//   DATA_DIR/jobs/<id>/{quads,triangles}.ply, diagnostics.json   the canonical results
//   DATA_DIR/jobs/<id>/cache/{quads,triangles}.{obj,drc}         other formats, made on request
//
// Every write goes to a temporary name, is fsynced, renamed into place, and the directory fsynced,
// so after a crash a file is either the old or the new version. A job directory appears whole:
// it is built as jobs/.new-<id> and renamed.
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "quadcloud/engine/status.h"
#include "quadcloud/proto/wire.h"

namespace quadcloud::server {

// A job whose record cannot be read: the store keeps its files until the job manager frees them.
struct UnreadableJob {
  std::string id;
  std::string reason;
  int64_t modified_ms = 0;  // when its files were last written (for retention)
};

class JobStore {
 public:
  virtual ~JobStore() = default;

  // Take the store for this process (kFailedPrecondition-like kIoError if another holds it),
  // create what is missing, remove leftovers of interrupted writes, count the bytes held.
  virtual Status init() = 0;

  // A fresh path for spooling an upload.
  virtual std::string new_spool_path() = 0;

  virtual std::string input_path(const std::string& id) const = 0;
  virtual std::string diagnostics_path(const std::string& id) const = 0;
  // A cache entry made on request (`name` a plain file name), deleted with the results.
  virtual std::string cache_path(const std::string& id, std::string_view name) const = 0;
  // kind: "quads" or "triangles". PLY is the canonical result; other formats are cache entries.
  virtual std::string result_path(const std::string& id, std::string_view kind, proto::MeshFormat format) const = 0;

  // Publish a new job: `spooled_input` moved in beside `record`, durably (fsync before return).
  virtual Status create(const proto::JobRecord& record, const std::string& spooled_input) = 0;
  // Replace the record atomically and durably.
  virtual Status save(const proto::JobRecord& record) = 0;
  // Every readable record; unreadable ones in `unreadable`.
  virtual std::vector<proto::JobRecord> load_all(std::vector<UnreadableJob>* unreadable) = 0;
  virtual Status remove_input(const std::string& id) = 0;
  // Results, diagnostics and cached conversions (retention); the record stays.
  virtual Status remove_results(const std::string& id) = 0;
  // The whole job.
  virtual Status remove(const std::string& id) = 0;

  // Bytes: try_charge() before writing n more (false: past --max-store-bytes), release() for bytes
  // charged and not kept, account_file() for a file written under a job's paths.
  virtual bool try_charge(int64_t bytes) = 0;
  virtual void release(int64_t bytes) = 0;
  virtual void account_file(const std::string& path) = 0;
  virtual int64_t bytes_used() const = 0;
  virtual int64_t max_bytes() const = 0;  // 0 = no limit
  // Recount from the backing store (corrects drift; the sweeper calls it).
  virtual void recount() = 0;
};

// The files both stores below keep, in one layout under a root directory (LocalJobStore's DATA_DIR,
// SharedJobStore's --store-dir): jobs/<id>/{input, diagnostics.json, {quads,triangles}.ply, cache/}
// and tmp/ for spools; and the bytes they hold, counted in this process (recount() walks the tree).
class JobFiles : public JobStore {
 public:
  std::string new_spool_path() override;
  std::string job_dir(const std::string& id) const;
  std::string input_path(const std::string& id) const override;
  std::string diagnostics_path(const std::string& id) const override;
  std::string cache_path(const std::string& id, std::string_view name) const override;
  std::string result_path(const std::string& id, std::string_view kind, proto::MeshFormat format) const override;
  Status remove_input(const std::string& id) override;
  Status remove_results(const std::string& id) override;
  Status remove(const std::string& id) override;
  bool try_charge(int64_t bytes) override;
  void release(int64_t bytes) override { used_ -= bytes; }
  void account_file(const std::string& path) override;
  int64_t bytes_used() const override { return used_.load(); }
  int64_t max_bytes() const override { return max_bytes_; }
  void recount() override;

 protected:
  JobFiles(const std::string& root, int64_t max_bytes);
  // Removes a file or a tree and uncounts its bytes; returns them (0 if it could not be removed).
  int64_t remove_counted(const std::string& path);
  // A new job directory, whole or not at all: built as jobs/.new-<id> with `spooled_input` moved in as
  // its input and whatever `fill` adds, then renamed into place and the jobs directory fsynced. On an
  // error the staging directory is removed (with the input).
  Status publish(const std::string& id, const std::string& spooled_input,
                 const std::function<Status(const std::string& staging)>& fill);

  const std::string jobs_dir_;
  const std::string tmp_dir_;
  std::atomic<int64_t> used_{0};

 private:
  const int64_t max_bytes_;
};

class LocalJobStore final : public JobFiles {
 public:
  explicit LocalJobStore(std::string data_dir, int64_t max_bytes = 0);
  ~LocalJobStore() override;

  Status init() override;
  Status create(const proto::JobRecord& record, const std::string& spooled_input) override;
  Status save(const proto::JobRecord& record) override;
  std::vector<proto::JobRecord> load_all(std::vector<UnreadableJob>* unreadable) override;

 private:
  std::string data_dir_;
  int lock_fd_ = -1;
};

// SharedJobStore: the files of the Redis backend (issue 12) on a directory every replica and worker
// mounts (--store-dir: NFS, a ReadWriteMany volume). Same layout as LocalJobStore's jobs/ and tmp/,
// without job.json (records live in Redis) and without the flock (many processes share it):
// create() moves the fsynced spool into jobs/.new-<id>/input and renames the directory into place,
// so another process sees a job's input whole or not at all; results go through
// write_file_durably (temporary name, fsync, rename). init() removes only leftovers older than
// `stale_s` (a spool another replica is writing right now is young). Bytes are counted per process
// (each recounts the tree): --max-store-bytes is approximate across processes.
// Retention and orphans are swept by RedisJobService (it knows which directories have a record).
class SharedJobStore final : public JobFiles {
 public:
  explicit SharedJobStore(std::string store_dir, int64_t max_bytes = 0, double stale_s = 3600);

  Status init() override;
  // Publishes the input only; the record is the caller's (Redis).
  Status create(const proto::JobRecord& record, const std::string& spooled_input) override;
  Status save(const proto::JobRecord&) override { return Status::ok(); }
  std::vector<proto::JobRecord> load_all(std::vector<UnreadableJob>*) override { return {}; }

  // For the Redis backend's sweep: the job directories on the store (not the .new- ones), with the
  // seconds since each was last changed; and removal of spools and .new- directories older than
  // `age_s` (leftovers of processes killed mid-upload), returning how many went.
  struct StoredJob {
    std::string id;
    double age_s = 0;
  };
  std::vector<StoredJob> job_dirs() const;
  int remove_stale(double age_s);

 private:
  std::string dir_;
  const double stale_s_;
};

// Write `bytes` to `path` through a temporary file, fsync, rename, fsync the directory.
Status write_file_durably(const std::string& path, std::string_view bytes);
// fsync a file or directory by path.
Status fsync_path(const std::string& path);
// True when a status came from a full disk (ENOSPC, EDQUOT).
bool is_no_space(const Status& status);

}  // namespace quadcloud::server
