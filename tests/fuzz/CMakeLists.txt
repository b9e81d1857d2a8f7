# libFuzzer targets (clang only): the PLY reader, the Draco decoder, the scanner readers, the streaming
# reduction (fuzz_stream), the multipart parser and the request-target decoder, built with
# -DQUADCLOUD_FUZZ=ON; scripts/fuzz.sh builds and runs them.
# Configure the whole build with -DQUADCLOUD_SANITIZE=address[,undefined] and CMAKE_CXX_FLAGS=-fsanitize=fuzzer-no-link
# so that quadcloud_io is instrumented too; each target links the fuzzer's main.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "QUADCLOUD_FUZZ needs clang++ (CXX=clang++), found ${CMAKE_CXX_COMPILER_ID}")
endif()
foreach(target fuzz_ply fuzz_draco fuzz_las fuzz_pcd fuzz_ptx fuzz_e57 fuzz_stream)
  add_executable(${target} ${target}.cpp)
  target_link_libraries(${target} PRIVATE quadcloud_io)
  target_compile_options(${target} PRIVATE -fsanitize=fuzzer,address)
  target_link_options(${target} PRIVATE -fsanitize=fuzzer,address)
endforeach()
# fuzz_e57 writes the page checksums with the reader's crc32c.
target_include_directories(fuzz_e57 PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
# fuzz_stream drives the reducing sink and the in-memory stream directly.
target_include_directories(fuzz_stream PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
# The server's parsers of request bytes: multipart uploads and request targets (path, query).
# The server's parsers, built from their own sources: not the whole server library (Beast), which
# CI would otherwise compile once more under ASan only for these two.
add_executable(fuzz_multipart fuzz_multipart.cpp ${PROJECT_SOURCE_DIR}/server/multipart.cpp)
target_link_libraries(fuzz_multipart PRIVATE quadcloud_core)
add_executable(fuzz_url fuzz_url.cpp ${PROJECT_SOURCE_DIR}/server/request_target.cpp)
foreach(target fuzz_multipart fuzz_url)
  target_include_directories(${target} PRIVATE ${PROJECT_SOURCE_DIR}/server)
  target_compile_options(${target} PRIVATE -fsanitize=fuzzer,address)
  target_link_options(${target} PRIVATE -fsanitize=fuzzer,address)
endforeach()
