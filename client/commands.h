// The subcommands of `quadcloud`, one function each: argv[0] is the subcommand's name.
// Each returns the process exit code (see main.cpp for the table of codes).
#pragma once

#include "quadcloud/engine/status.h"

namespace quadcloud::cli {

// Exit codes shared by every subcommand.
inline constexpr int kExitOk = 0;
inline constexpr int kExitFailure = 1;      // the job or the work failed
inline constexpr int kExitUsage = 2;        // bad command line
inline constexpr int kExitBadInput = 3;     // the input file cannot be read / was rejected
inline constexpr int kExitTimeout = 4;      // gave up waiting
inline constexpr int kExitUnavailable = 5;  // server unreachable or overloaded after retries
inline constexpr int kExitInterrupted = 130;  // cancelled by Ctrl-C

// Exit code of a local command that failed with `status`: input that cannot be read or meshed is
// kExitBadInput, bad options kExitUsage, cancellation kExitInterrupted, anything else kExitFailure.
inline int exit_code_for(const Status& status) {
  switch (status.code()) {
    case StatusCode::kParseError:
    case StatusCode::kUnsupported:
    case StatusCode::kTooLarge:
    case StatusCode::kNotFound:
    case StatusCode::kIoError:
    case StatusCode::kDegenerateInput:
      return kExitBadInput;
    case StatusCode::kInvalidArgument:
      return kExitUsage;
    case StatusCode::kCancelled:
      return kExitInterrupted;
    default:
      return kExitFailure;
  }
}

// Geometry files (engine/src/io): `info FILE` prints what a file holds as JSON; `convert IN OUT`
// converts between .ply, .drc, .obj and .xyz by extension.
int run_info(int argc, char** argv);
int run_convert(int argc, char** argv);
int run_mesh(int argc, char** argv);  // cmd_mesh.cpp: the engine locally
int run_field(int argc, char** argv);  // cmd_field.cpp: engine stages 2-6 and their debug output

// Remote (cmd_remote.cpp, against a server; --server URL or QUADCLOUD_SERVER): `submit FILE` prints
// the job id, `status ID`, `wait ID` (progress; resumable), `get ID` (mesh + diagnostics), `cancel ID`.
int run_submit(int argc, char** argv);
int run_status(int argc, char** argv);
int run_wait(int argc, char** argv);
int run_get(int argc, char** argv);
int run_cancel(int argc, char** argv);

}  // namespace quadcloud::cli
