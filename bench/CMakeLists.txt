# Benchmarks: the harness (run.py over `quadcloud mesh`), a cloud generator, micro-benchmarks.
add_executable(gen_cloud gen_cloud.cpp ${PROJECT_SOURCE_DIR}/tests/support/shapes.cpp)
target_include_directories(gen_cloud PRIVATE ${PROJECT_SOURCE_DIR}/tests)
target_link_libraries(gen_cloud PRIVATE quadcloud_io)

find_package(benchmark QUIET)
if(benchmark_FOUND)
  add_executable(micro_bench micro_bench.cpp ${PROJECT_SOURCE_DIR}/tests/support/shapes.cpp)
  target_include_directories(micro_bench PRIVATE ${PROJECT_SOURCE_DIR}/tests ${PROJECT_SOURCE_DIR}/engine/src)
  target_link_libraries(micro_bench PRIVATE quadcloud_engine benchmark::benchmark)
endif()

# The parse alone of a PLY file (the yardstick of `quadcloud info`'s goal in issue 14).
add_executable(parse_ply parse_ply.cpp)
target_include_directories(parse_ply PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
target_link_libraries(parse_ply PRIVATE quadcloud_io)

# estimate_noise() alone on an .xyz cloud (bench/README.md, "noise against curvature").
add_executable(noise_probe noise_probe.cpp)
target_include_directories(noise_probe PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
target_link_libraries(noise_probe PRIVATE quadcloud_engine)
