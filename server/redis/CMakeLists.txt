# server/redis/: the Redis building blocks of scale-out (issue 12): a hiredis connection, the job
# queue on a stream + consumer group, job records with compare-and-set transitions, per-job event
# streams. A library of its own, not part of quadcloud_server_lib: the embedded default links
# nothing of it. See README.md in this directory.
add_library(quadcloud_redis
  redis_client.cpp
  redis_events.cpp
  redis_jobs.cpp
  redis_queue.cpp
)
target_include_directories(quadcloud_redis PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(quadcloud_redis PUBLIC quadcloud_proto quadcloud_core PRIVATE PkgConfig::HIREDIS)
