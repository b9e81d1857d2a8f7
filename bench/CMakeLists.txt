# Benchmarks: the harness (run.py over `quadcloud mesh`), a cloud generator, micro-benchmarks.
add_executable(gen_cloud gen_cloud.cpp ${PROJECT_SOURCE_DIR}/tests/support/shapes.cpp)
target_include_directories(gen_cloud PRIVATE ${PROJECT_SOURCE_DIR}/tests)
target_link_libraries(gen_cloud PRIVATE quadcloud_io)
