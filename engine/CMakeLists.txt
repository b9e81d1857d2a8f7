# The engine: point cloud -> quad and triangle meshes. Links nothing of the server, proto or client.
# Each area lists its own sources explicitly.

# Core types and status.
add_library(quadcloud_core
  src/status.cpp
)
target_include_directories(quadcloud_core PUBLIC include PRIVATE src)
target_link_libraries(quadcloud_core PUBLIC Eigen3::Eigen nanoflann::nanoflann)

# Geometry I/O: the only code that parses bytes or includes Draco.
add_library(quadcloud_io
  src/io/io.cpp
  src/io/ply.cpp
  src/io/draco.cpp
  src/io/draco_preflight.cpp
  src/io/allocation_budget.cpp
  src/io/obj.cpp
  src/io/xyz.cpp
)
target_include_directories(quadcloud_io PUBLIC include PRIVATE src)
target_link_libraries(quadcloud_io PUBLIC quadcloud_core PRIVATE draco::draco)

# The pipeline stages and quadrangulate().
add_library(quadcloud_engine
  src/quadrangulate.cpp
  src/metrics.cpp
  src/stages/clean_mesh.cpp
  src/stages/mesh_field.cpp
  src/stages/cut.cpp
  src/stages/rounding.cpp
  src/stages/parameterize.cpp
  src/stages/extract_quads.cpp
  src/stages/knn_graph.cpp
  src/stages/normals.cpp
  src/stages/curvature.cpp
  src/stages/cross_field.cpp
  src/stages/singularities.cpp
  src/stages/field_pipeline.cpp
  src/stages/field_debug.cpp
  src/stages/subsample.cpp
  src/stages/surrogate_mesh.cpp
  src/stages/surface_projection.cpp
  src/stages/relax_quads.cpp
  src/topology_guard.cpp
)
target_include_directories(quadcloud_engine PUBLIC include PRIVATE src)
target_link_libraries(quadcloud_engine PUBLIC quadcloud_core PRIVATE quadcloud_io Threads::Threads)

# CHOLMOD (Debian SuiteSparse) for the large sparse solves of the parameterization stages.
find_library(CHOLMOD_LIBRARY cholmod REQUIRED)
target_link_libraries(quadcloud_engine PRIVATE ${CHOLMOD_LIBRARY})
