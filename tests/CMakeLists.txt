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

quadcloud_add_test(core_test SOURCES engine/status_test.cpp engine/metrics_test.cpp LIBS quadcloud_core)
quadcloud_add_test(surrogate_test SOURCES engine/subsample_test.cpp engine/surrogate_mesh_test.cpp
  engine/surface_projection_test.cpp LIBS quadcloud_engine)
target_include_directories(surrogate_test PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
quadcloud_add_test(param_test SOURCES engine/mesh_field_test.cpp engine/cut_test.cpp engine/parameterize_test.cpp
  engine/extract_quads_test.cpp LIBS quadcloud_engine)
target_include_directories(param_test PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)

# The service (issue 5): router, job manager and store without sockets.
quadcloud_add_test(server_test SOURCES server/router_test.cpp LIBS quadcloud_server_lib)
target_include_directories(server_test PRIVATE server)
