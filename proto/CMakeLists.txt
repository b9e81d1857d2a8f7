# proto/: the wire contract shared by server and client: OpenAPI 3.1 description (embedded at build
# time, served at /openapi.json) and the C++ wire types (job record, options, problem+json).
set(QUADCLOUD_OPENAPI_JSON ${CMAKE_CURRENT_SOURCE_DIR}/openapi.json)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${QUADCLOUD_OPENAPI_JSON})
file(READ ${QUADCLOUD_OPENAPI_JSON} QUADCLOUD_OPENAPI_TEXT)
configure_file(src/openapi_embed.cpp.in ${CMAKE_CURRENT_BINARY_DIR}/openapi_embed.cpp @ONLY)

add_library(quadcloud_proto
  src/wire.cpp
  ${CMAKE_CURRENT_BINARY_DIR}/openapi_embed.cpp
)
target_include_directories(quadcloud_proto PUBLIC include)
target_link_libraries(quadcloud_proto PUBLIC quadcloud_core nlohmann_json::nlohmann_json)
