#include "stage_diagnostics.h"

#include "quadcloud/engine/metrics.h"

namespace quadcloud {

void export_to(const FieldResult& field, Diagnostics& diag) {
  diag.counts["points_used"] = static_cast<double>(field.points_used);
  diag.counts["graph_edges"] = static_cast<double>(field.graph.num_edges());
  diag.counts["graph_components_dropped"] = field.graph.dropped_components;
  diag.counts["graph_points_dropped"] = static_cast<double>(field.graph.dropped_points);
  diag.counts["field_singularities_plus"] = field.singularities.count_plus;
  diag.counts["field_singularities_minus"] = field.singularities.count_minus;
  diag.counts["field_singularities_other"] = field.singularities.count_other;
}

void export_to(const SurrogateMesh& surrogate, Diagnostics& diag) {
  diag.counts["surrogate_vertices"] = static_cast<double>(surrogate.mesh.vertex_count());
  diag.counts["surrogate_faces"] = static_cast<double>(surrogate.mesh.face_count());
  diag.counts["surrogate_holes_filled"] = static_cast<double>(surrogate.holes_filled);
  diag.counts["surrogate_nonmanifold_fixes"] = static_cast<double>(surrogate.nonmanifold_fixes);
  diag.counts["surrogate_components_dropped"] = static_cast<double>(surrogate.components_dropped);
  if (surrogate.small_pieces_kept > 0) {
    diag.counts["surrogate_small_pieces_kept"] = static_cast<double>(surrogate.small_pieces_kept);
  }
  diag.counts["surrogate_holes_left_open"] = static_cast<double>(surrogate.holes_uncovered);
  diag.counts["surrogate_holes_unfillable"] = static_cast<double>(surrogate.holes_unfillable);
  diag.counts["surrogate_samples_merged"] = static_cast<double>(surrogate.samples_merged);
  const TopologyReport topology = compute_topology(surrogate.mesh);
  diag.counts["surrogate_euler"] = topology.euler;
  diag.counts["surrogate_boundary_loops"] = topology.boundary_loops;
  diag.counts["surrogate_components"] = topology.components;
}

void export_to(const ParamResult& param, Diagnostics& diag) {
  for (const StageTiming& t : param.timings) diag.timings.push_back(t);
  for (const std::string& w : param.warnings) diag.warnings.push_back(w);
  const ParamCounts& pc = param.counts;
  diag.counts["singularities_plus"] = pc.singularities_plus;
  diag.counts["singularities_minus"] = pc.singularities_minus;
  diag.counts["cut_edges"] = pc.cut_edges;
  diag.counts["integer_variables"] = pc.integer_variables;
  diag.counts["rounded_integers"] = pc.rounded_integers;
  diag.counts["foldovers_before_repair"] = pc.foldovers_before;
  diag.counts["foldovers_after_repair"] = pc.foldovers_after;
  diag.counts["traces_failed"] = pc.traces_failed;
  diag.counts["faces_dropped"] = pc.faces_dropped;
  diag.counts["conformal_min_scale"] = pc.conformal_min_scale;
  diag.counts["conformal_max_scale"] = pc.conformal_max_scale;
  diag.counts["conformal_clamped_vertices"] = pc.conformal_clamped_vertices;
  diag.counts["field_curl_unscaled"] = pc.field_curl_unscaled;
  diag.counts["field_curl_scaled"] = pc.field_curl_scaled;
}

void export_to(const CleanMeshReport& cleaned, Diagnostics& diag) {
  diag.counts["clean_faces_removed"] = static_cast<double>(cleaned.faces_removed);
  diag.counts["clean_vertices_split"] = static_cast<double>(cleaned.vertices_split);
  diag.counts["clean_holes_filled"] = static_cast<double>(cleaned.holes_filled);
  diag.counts["clean_large_holes_filled"] = static_cast<double>(cleaned.large_holes_filled);
  diag.counts["clean_hole_chord_splits"] = static_cast<double>(cleaned.hole_chord_splits);
}

void export_to(const RelaxQuadsReport& relaxed, Diagnostics& diag) {
  diag.counts["relax_angle_rms_before_deg"] = relaxed.angle_rms_before_deg;
  diag.counts["relax_moves_rejected"] = relaxed.moves_rejected;
  diag.counts["relax_moves_reverted"] = relaxed.moves_reverted;
  diag.counts["relax_heights_fitted"] = relaxed.heights_fitted;
  diag.counts["relax_reverted"] = relaxed.reverted ? 1 : 0;
  diag.counts["relax_rounds"] = relaxed.rounds;
  diag.counts["relax_crease_vertices"] = relaxed.crease_vertices;
  diag.counts["relax_corner_vertices"] = relaxed.corner_vertices;
  if (relaxed.filled_vertices > 0) diag.counts["relax_filled_vertices"] = relaxed.filled_vertices;
}

void export_reference(const CloudTopology& reference, double scale, Diagnostics& diag) {
  diag.counts["cloud_components"] = reference.components;
  diag.counts["cloud_boundary_loops"] = reference.boundary_loops;
  diag.counts["cloud_euler"] = reference.euler;
  diag.counts["cloud_topology_spacing"] = reference.spacing * scale;
  diag.counts["cloud_short_loops_filled"] = reference.short_loops;
  diag.counts["cloud_bridge_faces"] = reference.bridge_faces;
  diag.counts["cloud_euler_unbridged"] = reference.euler_unbridged;
  diag.counts["cloud_components_unbridged"] = reference.components_unbridged;
  diag.counts["cloud_unbridged_fragment_share"] = reference.unbridged_fragment_share;
}

void export_fine_reference(const CloudTopology& reference, Diagnostics& diag) {
  diag.counts["cloud_fine_components"] = reference.components;
  diag.counts["cloud_fine_boundary_loops"] = reference.boundary_loops;
  diag.counts["cloud_fine_euler"] = reference.euler;
  diag.counts["cloud_fine_bridge_faces"] = reference.bridge_faces;
  diag.counts["cloud_fine_euler_unbridged"] = reference.euler_unbridged;
  diag.counts["cloud_fine_components_unbridged"] = reference.components_unbridged;
  diag.counts["cloud_fine_unbridged_fragment_share"] = reference.unbridged_fragment_share;
}

}  // namespace quadcloud
