# `quadcloud`: the command-line tool (local commands and the service client).
add_executable(quadcloud
  main.cpp
  cmd_remote.cpp
  http_client.cpp
  cmd_info.cpp
  cmd_convert.cpp
  cmd_mesh.cpp
  cmd_field.cpp
  field_debug.cpp
)
target_link_libraries(quadcloud PRIVATE quadcloud_core quadcloud_io quadcloud_engine quadcloud_proto
  nlohmann_json::nlohmann_json)
target_compile_definitions(quadcloud PRIVATE QUADCLOUD_VERSION="${PROJECT_VERSION}")
target_link_libraries(quadcloud PRIVATE quadcloud_proto Boost::headers Threads::Threads)
# cmd_field.cpp runs the engine stages directly (engine/src/stages/field_pipeline.h).
target_include_directories(quadcloud PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
install(TARGETS quadcloud RUNTIME DESTINATION bin)
