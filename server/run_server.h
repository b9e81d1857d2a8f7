// The quadcloud-server program: configuration, store recovery, HTTP listener, SIGTERM drain.
#pragma once

#include "job_manager.h"

namespace quadcloud::server {

// Run until SIGTERM/SIGINT (drain: readyz 503, no new jobs, running jobs finish or are requeued
// within --grace, then exit). Returns the process exit code. `engine` runs the jobs.
int run_server(int argc, char** argv, EngineFn engine);

}  // namespace quadcloud::server
