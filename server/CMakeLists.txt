# server/: the HTTP job server (Boost.Beast/Asio 1.81, header-only), its durable job store and queue.
# quadcloud_server_lib holds everything but main(): the router and job manager are unit-tested
# without sockets (tests/server), and integration tests link a server with a test engine.
add_library(quadcloud_server_lib
  config.cpp
  digest.cpp
  http_server.cpp
  job_manager.cpp
  job_store.cpp
  log.cpp
  metrics.cpp
  multipart.cpp
  request_target.cpp
  router.cpp
  run_server.cpp
  static_files.cpp
  upload.cpp
  watchers.cpp
)
# OpenSSL (libssl-dev) for SHA-256 through EVP: uploads are hashed while they are spooled.
find_package(OpenSSL REQUIRED COMPONENTS Crypto)
target_include_directories(quadcloud_server_lib PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(quadcloud_server_lib
  PUBLIC quadcloud_proto quadcloud_io quadcloud_core Boost::headers Threads::Threads OpenSSL::Crypto)
target_compile_definitions(quadcloud_server_lib PUBLIC BOOST_ASIO_NO_DEPRECATED)
# The Redis backend (--redis, --role; issue 12) when hiredis was found (top-level CMakeLists.txt).
if(HIREDIS_FOUND)
  target_sources(quadcloud_server_lib PRIVATE redis_service.cpp)
  target_link_libraries(quadcloud_server_lib PUBLIC quadcloud_redis)
  target_compile_definitions(quadcloud_server_lib PRIVATE QUADCLOUD_HAVE_REDIS=1)
endif()

add_executable(quadcloud-server main.cpp)
target_link_libraries(quadcloud-server PRIVATE quadcloud_server_lib quadcloud_engine)
install(TARGETS quadcloud-server RUNTIME DESTINATION bin)
