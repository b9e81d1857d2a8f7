include(GoogleTest)

# Shapes generated in code (sphere, torus, cylinder, plane, double torus), seeded.
add_library(quadcloud_test_support support/shapes.cpp)
target_include_directories(quadcloud_test_support PUBLIC .)
target_link_libraries(quadcloud_test_support PUBLIC quadcloud_core)

# quadcloud_add_test(NAME SOURCES a.cpp b.cpp LIBS lib1 lib2)
function(quadcloud_add_test name)
  cmake_parse_arguments(T "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${T_SOURCES})
  target_link_libraries(${name} PRIVATE ${T_LIBS} quadcloud_test_support GTest::gtest_main)
  target_compile_definitions(${name} PRIVATE
    QUADCLOUD_SHARED_DATA="${PROJECT_SOURCE_DIR}/../shared/data")
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES LABELS ${name})
endfunction()

quadcloud_add_test(core_test SOURCES engine/status_test.cpp engine/metrics_test.cpp LIBS quadcloud_engine)
quadcloud_add_test(surrogate_test SOURCES engine/subsample_test.cpp engine/surrogate_mesh_test.cpp
  engine/surface_projection_test.cpp LIBS quadcloud_engine)
target_include_directories(surrogate_test PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
quadcloud_add_test(field_test SOURCES engine/knn_graph_test.cpp engine/normals_test.cpp engine/curvature_test.cpp
  engine/cross_field_test.cpp engine/singularities_test.cpp engine/field_pipeline_test.cpp LIBS quadcloud_engine)
target_include_directories(field_test PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
quadcloud_add_test(param_test SOURCES engine/rounding_test.cpp engine/mesh_field_test.cpp engine/cut_test.cpp engine/parameterize_test.cpp
  engine/extract_quads_test.cpp LIBS quadcloud_engine)
target_include_directories(param_test PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)

# The service (issue 5): router, job manager and store without sockets ...
quadcloud_add_test(server_test SOURCES server/router_test.cpp LIBS quadcloud_server_lib)
target_include_directories(server_test PRIVATE server)
# ... and integration tests against real server processes: quadcloud-test-server is the server
# program with the box test engine; RealEngine.* runs the shipped quadcloud-server.
add_executable(quadcloud-test-server integration/test_server_main.cpp)
target_link_libraries(quadcloud-test-server PRIVATE quadcloud_server_lib)
target_include_directories(quadcloud-test-server PRIVATE server)
quadcloud_add_test(integration_test SOURCES integration/integration_test.cpp ${PROJECT_SOURCE_DIR}/client/http_client.cpp
  LIBS quadcloud_proto quadcloud_io Boost::headers Threads::Threads)
target_include_directories(integration_test PRIVATE ${PROJECT_SOURCE_DIR}/client)
target_compile_definitions(integration_test PRIVATE
  QUADCLOUD_TEST_SERVER_BIN="$<TARGET_FILE:quadcloud-test-server>"
  QUADCLOUD_SERVER_BIN="$<TARGET_FILE:quadcloud-server>"
  QUADCLOUD_CLIENT_BIN="$<TARGET_FILE:quadcloud>"
  QUADCLOUD_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
add_dependencies(integration_test quadcloud-test-server quadcloud-server quadcloud)

# Geometry I/O: round trips, malformed input, interop with Debian's draco tools, `quadcloud info/convert`.
quadcloud_add_test(io_test SOURCES io/roundtrip_test.cpp io/malformed_test.cpp io/interop_test.cpp
  LIBS quadcloud_io)
# The CLI tests run the quadcloud binary when it is built (they skip otherwise, as in scripts/sanitize.sh).
if(TARGET quadcloud)
  target_compile_definitions(io_test PRIVATE QUADCLOUD_CLI="$<TARGET_FILE:quadcloud>")
endif()

# libFuzzer targets for the PLY reader and the Draco decoder (clang only): scripts/fuzz.sh.
if(QUADCLOUD_FUZZ)
  add_subdirectory(fuzz)
endif()
quadcloud_add_test(pipeline_test SOURCES engine/quadrangulate_test.cpp engine/clean_mesh_test.cpp LIBS quadcloud_engine)
quadcloud_add_test(topology_guard_test SOURCES engine/topology_guard_test.cpp LIBS quadcloud_engine)
target_include_directories(topology_guard_test PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
target_include_directories(pipeline_test PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
