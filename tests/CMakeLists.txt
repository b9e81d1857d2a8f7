include(GoogleTest)

# Shapes generated in code (sphere, torus, cylinder, plane, double torus), seeded.
add_library(quadcloud_test_support support/shapes.cpp)
target_include_directories(quadcloud_test_support PUBLIC .)
target_link_libraries(quadcloud_test_support PUBLIC quadcloud_core)

# main() of the programs that link the engine: gtest's, after the process policy of the quadcloud
# programs (limit_library_threads()).
add_library(quadcloud_test_main_engine OBJECT support/test_main.cpp)
target_link_libraries(quadcloud_test_main_engine PRIVATE quadcloud_engine GTest::gtest)

# quadcloud_add_test(NAME SOURCES a.cpp b.cpp LIBS lib1 lib2 [LOCK server])
# LOCK server: the tests start servers or job managers and wait on them (timeouts, polls), so they
# never run beside each other under `ctest -j` (CTest RESOURCE_LOCK); every such test takes it.
function(quadcloud_add_test name)
  cmake_parse_arguments(T "" "LOCK" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${T_SOURCES})
  if("quadcloud_engine" IN_LIST T_LIBS)
    target_link_libraries(${name} PRIVATE ${T_LIBS} quadcloud_test_support quadcloud_test_main_engine GTest::gtest)
  else()
    target_link_libraries(${name} PRIVATE ${T_LIBS} quadcloud_test_support GTest::gtest_main)
  endif()
  target_compile_definitions(${name} PRIVATE
    QUADCLOUD_SHARED_DATA="${PROJECT_SOURCE_DIR}/../shared/data")
  if(T_LOCK)
    gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES LABELS ${name} RESOURCE_LOCK ${T_LOCK})
  else()
    gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES LABELS ${name})
  endif()
endfunction()

quadcloud_add_test(core_test SOURCES engine/status_test.cpp engine/metrics_test.cpp LIBS quadcloud_engine)
# The process's thread pool (engine/src/parallel.h), on quadcloud_core alone (also run under TSan).
quadcloud_add_test(parallel_test SOURCES engine/parallel_test.cpp LIBS quadcloud_core)
target_include_directories(parallel_test PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
quadcloud_add_test(surrogate_test SOURCES engine/subsample_test.cpp engine/surrogate_mesh_test.cpp
  engine/surface_projection_test.cpp LIBS quadcloud_engine)
target_include_directories(surrogate_test PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
quadcloud_add_test(field_test SOURCES engine/knn_graph_test.cpp engine/normals_test.cpp engine/curvature_test.cpp
  engine/cross_field_test.cpp engine/singularities_test.cpp engine/field_pipeline_test.cpp
  ${PROJECT_SOURCE_DIR}/client/field_debug.cpp LIBS quadcloud_engine quadcloud_io)
target_include_directories(field_test PRIVATE ${PROJECT_SOURCE_DIR}/engine/src ${PROJECT_SOURCE_DIR}/client)
quadcloud_add_test(param_test SOURCES engine/spd_solver_test.cpp engine/rounding_test.cpp engine/mesh_field_test.cpp engine/cut_test.cpp engine/parameterize_test.cpp engine/conformal_scale_test.cpp
  engine/extract_quads_test.cpp LIBS quadcloud_engine)
target_include_directories(param_test PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)

# The service (issue 5): router, job manager and store without sockets ...
quadcloud_add_test(server_test SOURCES server/router_test.cpp server/static_files_test.cpp LIBS quadcloud_server_lib LOCK server)
# Same input and options, same bytes at 1 and 2 threads (the service's --threads-per-job policy).
quadcloud_add_test(determinism_test SOURCES engine/determinism_test.cpp LIBS quadcloud_engine quadcloud_io)
target_include_directories(server_test PRIVATE server)
# ... and integration tests against real server processes: quadcloud-test-server is the server
# program with the box test engine; RealEngine.* runs the shipped quadcloud-server.
add_executable(quadcloud-test-server integration/test_server_main.cpp)
target_link_libraries(quadcloud-test-server PRIVATE quadcloud_server_lib)
target_include_directories(quadcloud-test-server PRIVATE server)
quadcloud_add_test(integration_test SOURCES integration/integration_test.cpp ${PROJECT_SOURCE_DIR}/client/http_client.cpp
  LIBS quadcloud_proto quadcloud_io Boost::headers Threads::Threads LOCK server)
target_include_directories(integration_test PRIVATE ${PROJECT_SOURCE_DIR}/client)
target_compile_definitions(integration_test PRIVATE
  QUADCLOUD_TEST_SERVER_BIN="$<TARGET_FILE:quadcloud-test-server>"
  QUADCLOUD_SERVER_BIN="$<TARGET_FILE:quadcloud-server>"
  QUADCLOUD_CLIENT_BIN="$<TARGET_FILE:quadcloud>"
  QUADCLOUD_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
# QUADCLOUD_INTEGRATION_ENGINE_PROGRAMS=OFF (scripts/tsan.sh): building integration_test does not
# build the two programs that link the engine; the tests then take them from the environment.
option(QUADCLOUD_INTEGRATION_ENGINE_PROGRAMS "integration_test builds quadcloud-server and quadcloud" ON)
add_dependencies(integration_test quadcloud-test-server)
if(QUADCLOUD_INTEGRATION_ENGINE_PROGRAMS)
  add_dependencies(integration_test quadcloud-server quadcloud)
endif()

# Geometry I/O: round trips, malformed input, interop with Debian's draco tools, `quadcloud info/convert`.
quadcloud_add_test(io_test SOURCES io/roundtrip_test.cpp io/malformed_test.cpp io/interop_test.cpp
  io/scan_formats_test.cpp io/summary_test.cpp LIBS quadcloud_io)
# The scanner-format tests call the readers' helpers (crc32c, lzf_decompress) directly.
target_include_directories(io_test PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
# Writes the scanner-format fixtures to a folder (fuzz seeds, checks by independent readers); not a test.
add_executable(scan_fixtures_dump io/scan_fixtures_dump.cpp)
target_link_libraries(scan_fixtures_dump PRIVATE quadcloud_core)
target_include_directories(scan_fixtures_dump PRIVATE ${PROJECT_SOURCE_DIR}/tests)
# The CLI tests run the quadcloud binary when it is built (they skip otherwise, as in scripts/sanitize.sh).
if(TARGET quadcloud)
  target_compile_definitions(io_test PRIVATE QUADCLOUD_CLI="$<TARGET_FILE:quadcloud>")
endif()

# libFuzzer targets for the PLY reader and the Draco decoder (clang only): scripts/fuzz.sh.
if(QUADCLOUD_FUZZ)
  add_subdirectory(fuzz)
endif()
quadcloud_add_test(pipeline_test SOURCES engine/quadrangulate_test.cpp engine/clean_mesh_test.cpp LIBS quadcloud_engine)
quadcloud_add_test(topology_guard_test SOURCES engine/topology_guard_test.cpp LIBS quadcloud_engine quadcloud_io)
target_include_directories(topology_guard_test PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
quadcloud_add_test(acute_edge_test SOURCES engine/acute_edge_test.cpp LIBS quadcloud_engine)
target_include_directories(acute_edge_test PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
target_include_directories(pipeline_test PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
# quadrangulate() under failing allocations (this program replaces operator new).
quadcloud_add_test(alloc_failure_test SOURCES engine/alloc_failure_test.cpp LIBS quadcloud_engine)

# The image and its runtime package list (no Docker engine here): the Dockerfile's stages, user and
# health check parsed, and every shared library of the shipped binaries covered by
# docker/runtime-packages.txt (tests/deploy/check_deploy.py).
find_package(Python3 COMPONENTS Interpreter)
if(Python3_Interpreter_FOUND)
  add_test(NAME Deploy.Dockerfile
    COMMAND Python3::Interpreter ${CMAKE_CURRENT_SOURCE_DIR}/deploy/check_deploy.py dockerfile ${PROJECT_SOURCE_DIR})
  add_test(NAME Deploy.RuntimeLibraries
    COMMAND Python3::Interpreter ${CMAKE_CURRENT_SOURCE_DIR}/deploy/check_deploy.py runtime-libs ${PROJECT_SOURCE_DIR}
            $<TARGET_FILE:quadcloud-server> $<TARGET_FILE:quadcloud>)
  # Scale-out deployment files (issue 12), parsed with python3-yaml.
  add_test(NAME Deploy.Compose
    COMMAND Python3::Interpreter ${CMAKE_CURRENT_SOURCE_DIR}/deploy/check_deploy.py compose ${PROJECT_SOURCE_DIR})
  add_test(NAME Deploy.Kubernetes
    COMMAND Python3::Interpreter ${CMAKE_CURRENT_SOURCE_DIR}/deploy/check_deploy.py kubernetes ${PROJECT_SOURCE_DIR})
endif()

# Scale-out (issue 12) against real processes: redis-server, 2 API replicas and 2 workers of
# quadcloud-test-server on one store directory (tests/integration/scaleout_test.py); skipped
# (77) without redis-server.
if(Python3_Interpreter_FOUND AND TARGET quadcloud_redis)
  foreach(scenario round-robin worker-kill api-kill redis-restart worker-drain attempts retention)
    add_test(NAME Scaleout.${scenario}
      COMMAND Python3::Interpreter ${CMAKE_CURRENT_SOURCE_DIR}/integration/scaleout_test.py ${scenario}
              $<TARGET_FILE:quadcloud-test-server>)
    set_tests_properties(Scaleout.${scenario} PROPERTIES SKIP_RETURN_CODE 77 RESOURCE_LOCK server TIMEOUT 240
                         LABELS scaleout)
  endforeach()
  add_test(NAME Scaleout.readme
    COMMAND Python3::Interpreter ${CMAKE_CURRENT_SOURCE_DIR}/integration/scaleout_test.py readme
            $<TARGET_FILE:quadcloud-test-server>)
  set_tests_properties(Scaleout.readme PROPERTIES SKIP_RETURN_CODE 77 RESOURCE_LOCK server TIMEOUT 240
                       LABELS scaleout ENVIRONMENT "QUADCLOUD_CLIENT=$<TARGET_FILE:quadcloud>")
endif()

# The web page (issue 15) in headless Debian chromium (playwright-core, resolved from web/node_modules)
# against the real quadcloud-server; skipped, with the reason, when node or chromium is missing.
find_program(QUADCLOUD_NODE node)
if(QUADCLOUD_NODE)
  add_test(NAME WebPage.Browser
    COMMAND ${QUADCLOUD_NODE} ${PROJECT_SOURCE_DIR}/web/test/browser_test.mjs
            --server $<TARGET_FILE:quadcloud-server> --out ${CMAKE_BINARY_DIR}/web-test)
else()
  add_test(NAME WebPage.Browser COMMAND sh -c "echo 'SKIP: node is not installed (Debian package nodejs)'; exit 77")
endif()
set_tests_properties(WebPage.Browser PROPERTIES SKIP_RETURN_CODE 77 RESOURCE_LOCK server TIMEOUT 180 LABELS web)
if(QUADCLOUD_NODE)
  # The page's reading of quadcloud's Draco polygons (web/app/topology.js), in node alone.
  add_test(NAME WebPage.Topology COMMAND ${QUADCLOUD_NODE} --test ${PROJECT_SOURCE_DIR}/web/test/topology_test.mjs)
  set_tests_properties(WebPage.Topology PROPERTIES LABELS web)
endif()

# The Redis building blocks of issue 12 (server/redis) against a real redis-server on a free
# loopback port; skipped when redis-server is not installed. RESOURCE_LOCK redis: they start servers.
if(TARGET quadcloud_redis)
  add_library(quadcloud_redis_test_support redis/redis_server.cpp)
  target_include_directories(quadcloud_redis_test_support PUBLIC redis)
  target_link_libraries(quadcloud_redis_test_support PUBLIC quadcloud_redis)
  add_executable(redis_test_worker redis/redis_test_worker.cpp)
  target_link_libraries(redis_test_worker PRIVATE quadcloud_redis)
  add_executable(redis_test redis/redis_client_test.cpp redis/redis_queue_test.cpp redis/redis_jobs_test.cpp
    redis/redis_outage_test.cpp)
  target_link_libraries(redis_test PRIVATE quadcloud_redis_test_support GTest::gtest_main)
  target_compile_definitions(redis_test PRIVATE QUADCLOUD_REDIS_TEST_WORKER="$<TARGET_FILE:redis_test_worker>")
  add_dependencies(redis_test redis_test_worker)
  gtest_discover_tests(redis_test DISCOVERY_TIMEOUT 60 PROPERTIES LABELS redis_test RESOURCE_LOCK redis TIMEOUT 120)
  # Latency per operation and round trips per job lifecycle (run by hand: build/tests/redis_bench).
  add_executable(redis_bench redis/redis_bench.cpp)
  target_link_libraries(redis_bench PRIVATE quadcloud_redis_test_support)
endif()

# Streaming ingest and the O(N) input passes (issue 14): cleaning, PLY batches, the reducing sink.
quadcloud_add_test(stream_test SOURCES io/stream_test.cpp LIBS quadcloud_engine quadcloud_io)
target_include_directories(stream_test PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
if(TARGET quadcloud)
  target_compile_definitions(stream_test PRIVATE QUADCLOUD_CLI="$<TARGET_FILE:quadcloud>")
endif()
# Several scans registered to each other before meshing (stages/register_scans.h).
quadcloud_add_test(register_scans_test SOURCES engine/register_scans_test.cpp LIBS quadcloud_engine)
target_include_directories(register_scans_test PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
