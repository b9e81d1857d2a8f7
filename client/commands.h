// The subcommands of `quadcloud`, one function each: argv[0] is the subcommand's name.
// Each returns the process exit code (see main.cpp for the table of codes).
#pragma once

namespace quadcloud::cli {

// Exit codes shared by every subcommand.
inline constexpr int kExitOk = 0;
inline constexpr int kExitFailure = 1;      // the job or the work failed
inline constexpr int kExitUsage = 2;        // bad command line
inline constexpr int kExitBadInput = 3;     // the input file cannot be read / was rejected
inline constexpr int kExitTimeout = 4;      // gave up waiting
inline constexpr int kExitUnavailable = 5;  // server unreachable or overloaded after retries

}  // namespace quadcloud::cli
