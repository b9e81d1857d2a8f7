// Stage 9, last step: clean the extracted polygon mesh (ENGINE.md: "remove non-manifold elements,
// fill small holes, orient"). Extraction can leave a few faces on an edge used three times, a
// vertex whose faces form two fans, or a small hole where iso-line traces failed next to a
// singularity or a remaining foldover.
#pragma once

#include <cstdint>
#include <functional>
#include <vector>

#include "quadcloud/engine/mesh.h"

namespace quadcloud {

struct CleanMeshOptions {
  int max_hole_edges = 16;  // boundary loops of at most this many edges are filled; 0 fills nothing
  bool quads_only = false;  // fill only with quads (loops of odd length stay open)
  // Longer loops (up to max_large_hole_edges) are filled when `fill_large_hole` says so, given the
  // loop's vertices in order: the caller knows which loops are holes and which real boundaries.
  // They get a vertex at their centroid and a fan of quads around it.
  int max_large_hole_edges = 256;
  std::function<bool(const std::vector<int32_t>& loop)> fill_large_hole;
  // When set, a loop of at most max_hole_edges stays open where it says so (a real boundary: the
  // open ends of a tube meshed at 9 edges around were filled as small holes).
  std::function<bool(const std::vector<int32_t>& loop)> keep_small_hole;
};

struct CleanMeshReport {
  int64_t faces_removed = 0;     // faces on non-manifold or doubly-directed edges, or degenerate
  int64_t vertices_split = 0;    // extra copies made for vertices with more than one face fan
  int64_t holes_filled = 0;      // small boundary loops closed
  int64_t large_holes_filled = 0;  // longer loops closed on the caller's word (fill_large_hole)
  int64_t hole_faces_added = 0;  // faces that closed them
  int64_t hole_chord_splits = 0;  // ragged loops split along a chord into two to fill each
  int64_t vertices_removed = 0;  // vertices no face uses any more
  // The large filled holes' loop vertices and the vertices their fills added (indices into the
  // cleaned mesh, ascending): their quads bend where the fill is rough, which the relaxation must
  // not take for a crease of the surface.
  std::vector<int32_t> filled_vertices;
};

// Cleans `mesh` in place: drops degenerate faces and every face on an edge used by more than two
// faces or twice in the same direction, splits non-manifold vertices into one copy per fan, fills
// boundary loops of up to options.max_hole_edges edges (a fan of quads from one loop vertex, a
// triangle last when the loop is odd) and the longer ones fill_large_hole picks (a centre vertex),
// and removes unused vertices. Orientation follows the surrounding faces. Deterministic.
CleanMeshReport clean_polygon_mesh(Mesh& mesh, const CleanMeshOptions& options = {});

}  // namespace quadcloud
