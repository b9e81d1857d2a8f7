// Diagnostics: what every engine run reports besides its meshes.
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "quadcloud/engine/metrics.h"

namespace quadcloud {

// What cleaning on load did to the input (engine/src/io).
struct CleaningReport {
  int64_t points_in = 0;          // points in the file
  int64_t non_finite_dropped = 0; // NaN or Inf coordinates
  int64_t duplicates_merged = 0;  // exact duplicates of an earlier point
  int64_t points_out = 0;         // points left
};

struct StageTiming {
  std::string stage;   // stage name, as reported to Progress
  double seconds = 0;  // wall time
};

struct Diagnostics {
  CleaningReport cleaning;
  std::vector<StageTiming> timings;      // in pipeline order; some stages run side by side
  double total_seconds = 0;              // wall time of the whole run (0: unknown, the timings' sum)
  std::vector<std::string> warnings;     // human-readable, one line each
  std::map<std::string, double> counts;  // named figures of the stages: "graph_edges", "singularities_plus", ...
  MeshMetrics quad_metrics;
  MeshMetrics triangle_metrics;
};

}  // namespace quadcloud
