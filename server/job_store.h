// JobStore: the durable job store on local disk (the embedded default, nothing to install).
//
//   DATA_DIR/tmp/                 spooled uploads (deleted on start)
//   DATA_DIR/jobs/<id>/job.json   the job record (proto::JobRecord JSON)
//   DATA_DIR/jobs/<id>/input      the uploaded geometry, as received
//   DATA_DIR/jobs/<id>/{quads,triangles}.{ply,obj,drc}, diagnostics.json   results
//
// Every write goes to a temporary name, is fsynced, renamed into place, and the directory fsynced,
// so after a crash a file is either the old or the new version. A job directory appears whole:
// it is built as jobs/.new-<id> and renamed.
#pragma once

#include <string>
#include <vector>

#include "quadcloud/engine/status.h"
#include "quadcloud/proto/wire.h"

namespace quadcloud::server {

class JobStore {
 public:
  explicit JobStore(std::string data_dir);

  // Create the directories, remove leftovers of an interrupted write (tmp/*, jobs/.new-*).
  Status init();

  // A fresh path under tmp/ for spooling an upload.
  std::string new_spool_path();

  std::string job_dir(const std::string& id) const;
  std::string input_path(const std::string& id) const;
  std::string diagnostics_path(const std::string& id) const;
  // kind: "quads" or "triangles".
  std::string result_path(const std::string& id, std::string_view kind, proto::MeshFormat format) const;

  // Move `spooled_input` into a new job directory with `record`, durably (fsync before return).
  Status create(const proto::JobRecord& record, const std::string& spooled_input);
  // Replace job.json atomically and durably.
  Status save(const proto::JobRecord& record);
  // Every readable record; unreadable ones are logged into `problems` and skipped.
  std::vector<proto::JobRecord> load_all(std::vector<std::string>* problems);
  // Delete result files and diagnostics (retention), keep the record and input.
  Status remove_results(const std::string& id);
  // Delete the whole job directory.
  Status remove(const std::string& id);

 private:
  std::string data_dir_;
  std::string jobs_dir_;
  std::string tmp_dir_;
};

// Write `bytes` to `path` through a temporary file, fsync, rename, fsync the directory.
Status write_file_durably(const std::string& path, std::string_view bytes);
// fsync a file or directory by path.
Status fsync_path(const std::string& path);

}  // namespace quadcloud::server
