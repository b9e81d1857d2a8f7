// What each stage's result adds to the diagnostics of a run (quadcloud/engine/diagnostics.h): its
// named figures in Diagnostics::counts (the names are part of the output: README, the service's
// clients and bench/run.py read them), and for the sub-pipelines their stage timings and warnings.
#pragma once

#include "quadcloud/engine/diagnostics.h"
#include "stages/clean_mesh.h"
#include "stages/field_pipeline.h"
#include "stages/parameterize.h"
#include "stages/relax_quads.h"
#include "stages/surrogate_mesh.h"
#include "topology_guard.h"

namespace quadcloud {

// Stages 2-6: "points_used", "graph_edges", "graph_components_dropped", "graph_points_dropped",
// "field_singularities_plus", "_minus", "_other" (not the timings: the two halves report them apart).
void export_to(const FieldResult& field, Diagnostics& diag);

// Stage 7: "surrogate_vertices", "_faces", "_holes_filled", "_nonmanifold_fixes",
// "_components_dropped", "_holes_left_open", "_holes_unfillable", "_samples_merged",
// "_small_pieces_kept" (when any: SurrogateOptions::min_piece_area), and the surrogate's topology: "surrogate_euler", "_boundary_loops", "_components".
void export_to(const SurrogateMesh& surrogate, Diagnostics& diag);

// Stages 7-9 on the surrogate: their timings and warnings, "singularities_plus", "_minus",
// "cut_edges", "integer_variables", "rounded_integers", "foldovers_before_repair", "_after_repair",
// "traces_failed", "faces_dropped".
void export_to(const ParamResult& param, Diagnostics& diag);

// The clean-up of the quads: "clean_faces_removed", "_vertices_split", "_holes_filled",
// "_large_holes_filled".
void export_to(const CleanMeshReport& cleaned, Diagnostics& diag);

// The angle relaxation: "relax_angle_rms_before_deg", "relax_moves_rejected", "_moves_reverted",
// "relax_reverted" (0 or 1), "relax_crease_vertices", "_corner_vertices".
void export_to(const RelaxQuadsReport& relaxed, Diagnostics& diag);

// The topology guard's references: the coarse one as "cloud_components", "_boundary_loops", "_euler",
// "_topology_spacing" (its spacing times `scale`, input units), "_short_loops_filled",
// "_bridge_faces", "_euler_unbridged"; the fine one as "cloud_fine_components", "_boundary_loops",
// "_euler".
void export_reference(const CloudTopology& reference, double scale, Diagnostics& diag);
void export_fine_reference(const CloudTopology& reference, Diagnostics& diag);

}  // namespace quadcloud
