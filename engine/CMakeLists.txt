# The engine: point cloud -> quad and triangle meshes. Links nothing of the server, proto or client.
# Each area lists its own sources explicitly.

# Core types and status.
add_library(quadcloud_core
  src/status.cpp
  src/parallel.cpp
)
target_include_directories(quadcloud_core PUBLIC include PRIVATE src)
target_link_libraries(quadcloud_core PUBLIC Eigen3::Eigen nanoflann::nanoflann Threads::Threads)

# Geometry I/O: the only code that parses bytes or includes Draco.
# The Draco codec: draco.cpp and the allocation cap of its decoder (io/allocation_budget.h) are
# linked with the static libdraco into one relocatable object, draco_confined.o, in which calls to
# operator new/delete go to the cap's wrappers (`ld -r --wrap`): the cap applies to libdraco's code
# only, and no program that links quadcloud_io has its global operator new replaced.
add_library(quadcloud_draco_parts OBJECT src/io/draco.cpp src/io/allocation_budget.cpp)
target_include_directories(quadcloud_draco_parts PRIVATE include src)
target_link_libraries(quadcloud_draco_parts PRIVATE quadcloud_core draco::draco_static)
if(QUADCLOUD_SANITIZE MATCHES "undefined")
  # libdraco's inline header code loads bool fields straight from decoded bytes (fuzz_draco found
  # "load of value 211, which is not a valid value for type 'const bool'" in
  # draco/attributes/geometry_attribute.h): Draco's undefined behaviour, not ours. UBSan is off in
  # the one file that includes Draco's headers; AddressSanitizer stays on there.
  set_source_files_properties(src/io/draco.cpp PROPERTIES COMPILE_OPTIONS -fno-sanitize=undefined)
endif()
get_target_property(QUADCLOUD_DRACO_ARCHIVE draco::draco_static IMPORTED_LOCATION_NONE)
if(NOT QUADCLOUD_DRACO_ARCHIVE)
  get_target_property(QUADCLOUD_DRACO_ARCHIVE draco::draco_static LOCATION)
endif()
# The forms libdraco 1.5 calls (nm -u libdraco.a) and unsized delete; a wrapped form that no input
# calls would leave its __real_ reference unresolved.
set(QUADCLOUD_WRAPPED_ALLOCATION _Znwm _Znam _ZnwmRKSt9nothrow_t _ZdlPv _ZdaPv _ZdlPvm _ZdaPvm)
list(TRANSFORM QUADCLOUD_WRAPPED_ALLOCATION PREPEND "--wrap=" OUTPUT_VARIABLE QUADCLOUD_WRAP_FLAGS)
set(QUADCLOUD_DRACO_OBJECT ${CMAKE_CURRENT_BINARY_DIR}/draco_confined.o)
add_custom_command(OUTPUT ${QUADCLOUD_DRACO_OBJECT}
  COMMAND ${CMAKE_LINKER} -r -o ${QUADCLOUD_DRACO_OBJECT} $<TARGET_OBJECTS:quadcloud_draco_parts>
    ${QUADCLOUD_DRACO_ARCHIVE} ${QUADCLOUD_WRAP_FLAGS}
  DEPENDS quadcloud_draco_parts $<TARGET_OBJECTS:quadcloud_draco_parts> ${QUADCLOUD_DRACO_ARCHIVE}
  COMMAND_EXPAND_LISTS VERBATIM
  COMMENT "Linking libdraco with the decoder's allocation cap (draco_confined.o)")
set_source_files_properties(${QUADCLOUD_DRACO_OBJECT} PROPERTIES EXTERNAL_OBJECT TRUE GENERATED TRUE)

add_library(quadcloud_io
  src/io/io.cpp
  src/io/clean.cpp
  src/io/stream.cpp
  src/io/reducing_sink.cpp
  src/io/summary_sink.cpp
  src/io/ply.cpp
  src/io/draco_preflight.cpp
  src/io/obj.cpp
  src/io/xyz.cpp
  src/io/las.cpp
  src/io/pcd.cpp
  src/io/ptx.cpp
  src/io/e57.cpp
  ${QUADCLOUD_DRACO_OBJECT}
)
target_include_directories(quadcloud_io PUBLIC include PRIVATE src)
target_link_libraries(quadcloud_io PUBLIC quadcloud_core PRIVATE pugixml::pugixml Threads::Threads)

# The pipeline stages and quadrangulate().
add_library(quadcloud_engine
  src/quadrangulate.cpp
  src/stage_diagnostics.cpp
  src/stages/estimate.cpp
  src/stages/sheets.cpp
  src/stages/register_scans.cpp
  src/stages/working_cloud.cpp
  src/metrics.cpp
  src/stages/clean_mesh.cpp
  src/stages/mesh_field.cpp
  src/stages/cut.cpp
  src/spd_solver.cpp
  src/library_threads.cpp
  src/knn_index.cpp
  src/stages/rounding.cpp
  src/stages/parameterize.cpp
  src/stages/conformal_scale.cpp
  src/stages/size_field.cpp
  src/stages/extract_quads.cpp
  src/stages/knn_graph.cpp
  src/stages/normals.cpp
  src/stages/curvature.cpp
  src/stages/cross_field.cpp
  src/stages/singularities.cpp
  src/stages/field_pipeline.cpp
  src/stages/subsample.cpp
  src/stages/surrogate_mesh.cpp
  src/stages/surface_projection.cpp
  src/stages/relax_quads.cpp
  src/topology_guard.cpp
)
target_include_directories(quadcloud_engine PUBLIC include PRIVATE src)
target_link_libraries(quadcloud_engine PUBLIC quadcloud_core PRIVATE quadcloud_io Threads::Threads ${CMAKE_DL_LIBS})

# CHOLMOD (Debian SuiteSparse) for the large sparse solves of the parameterization stages.
find_library(CHOLMOD_LIBRARY cholmod REQUIRED)
find_library(SUITESPARSECONFIG_LIBRARY suitesparseconfig REQUIRED)  # SuiteSparse_config: CHOLMOD's allocator
target_link_libraries(quadcloud_engine PRIVATE ${CHOLMOD_LIBRARY} ${SUITESPARSECONFIG_LIBRARY})
