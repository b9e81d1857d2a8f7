// `quadcloud field IN [--debug-dir DIR]`: run engine stages 2-6 (kNN graph, normals, curvature,
// cross field, singularities) on a cloud and print one JSON object; optionally write debug PLY files.
#include <CLI/CLI.hpp>

#include <algorithm>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <string>

#include "commands.h"
#include "quadcloud/engine/io.h"
#include "field_debug.h"
#include "stages/field_pipeline.h"

namespace quadcloud::cli {
int run_field(int argc, char** argv) {
  CLI::App app{"Stages 2-6 (neighbourhoods, normals, curvature, cross field, singularities) on a cloud; prints JSON.",
               "quadcloud field"};
  std::string in, debug_dir;
  FieldOptions options;
  app.add_option("input", in, "input point cloud (.ply, .drc, .xyz, .obj)")->required();
  app.add_option("--debug-dir", debug_dir, "write field_points.ply, field_cross.ply, field_singularities.ply here");
  int fit_k = 0;
  app.add_option("--k", fit_k, "neighbours per point for the normal and curvature fits (0 = defaults 16 / 20)");
  app.add_option("--graph-k", options.graph.k, "neighbours per point in the pruned graph")->capture_default_str();
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? kExitOk : kExitUsage;
  }
  if (fit_k > 0) {
    options.fit_k = std::max(fit_k, options.graph.k);
    options.normals.k = fit_k;
    options.curvature.k = fit_k;
  }
  StatusOr<LoadedCloud> loaded = read_point_cloud_file(in);
  if (!loaded.is_ok()) {
    std::fprintf(stderr, "quadcloud field: %s\n", loaded.status().to_string().c_str());
    return exit_code_for(loaded.status());
  }
  const PointCloud& cloud = loaded->cloud;
  StatusOr<FieldResult> result = compute_field(cloud, options);
  if (!result.is_ok()) {
    std::fprintf(stderr, "quadcloud field: %s\n", result.status().to_string().c_str());
    return exit_code_for(result.status());
  }
  const FieldResult& r = *result;
  if (!debug_dir.empty()) {
    const Status written = write_field_debug(debug_dir, cloud, r);
    if (!written.is_ok()) {
      std::fprintf(stderr, "quadcloud field: %s\n", written.to_string().c_str());
      return kExitFailure;
    }
  }
  const SingularityResult& s = r.singularities;
  nlohmann::ordered_json timings = nlohmann::ordered_json::object();
  for (const StageTiming& t : r.timings) timings[t.stage] = t.seconds;
  nlohmann::ordered_json out = {
      {"input", in},
      {"points_read", static_cast<int64_t>(cloud.size())},
      {"points_used", r.points_used},
      {"graph_edges", r.graph.num_edges()},
      {"graph_components", r.graph.num_components},
      {"dropped_components", r.graph.dropped_components},
      {"dropped_points", r.graph.dropped_points},
      {"input_normals_used", r.orientation.input_directions_used},
      {"singularities", {{"+1/4", s.count_plus}, {"-1/4", s.count_minus}, {"other", s.count_other}}},
      // Poincare-Hopf: on a closed surface the indices sum to chi = 2 - 2g (#(+1/4) - #(-1/4) = 8 - 8g).
      {"index_sum", s.index_sum_quarters / 4.0},
      {"genus_if_closed", (2.0 - s.index_sum_quarters / 4.0) / 2.0},
      {"cancelled_pairs", s.cancelled_pairs},
      {"open_boundary_loops_skipped", s.holes_skipped},
      {"hole_loops_measured", s.holes_measured},
      {"unclosed_loops", s.loops_unclosed},
      {"timings_s", timings},
      {"total_s", r.total_seconds},
  };
  if (!debug_dir.empty()) out["debug_dir"] = debug_dir;
  std::printf("%s\n", out.dump().c_str());
  return kExitOk;
}

}  // namespace quadcloud::cli
