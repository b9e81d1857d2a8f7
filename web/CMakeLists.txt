# web/: the viewer page quadcloud-server serves at / (issue 15). Laid out in
# ${CMAKE_BINARY_DIR}/share/quadcloud/web and installed to share/quadcloud/web, so the server finds
# it at <its directory>/../share/quadcloud/web both in the build tree and installed:
#   index.html          from index.html.in, with three's pinned version in the import map
#   app/...             the page's modules and styles, as written
#   vendor/three-V/...  the files of npm's `three` the page uses (web/node_modules, `npm ci` by
#                       scripts/setup.sh from web/package-lock.json): the core, DRACOLoader,
#                       OrbitControls and the Draco decoder three ships
set(web_out ${CMAKE_BINARY_DIR}/share/quadcloud/web)
set(three_dir ${CMAKE_CURRENT_SOURCE_DIR}/node_modules/three)
if(NOT EXISTS ${three_dir}/package.json)
  message(WARNING "web: ${three_dir} is missing (run scripts/setup.sh or `npm ci --prefix web`); "
                  "the server will answer / with 404 until it is there")
  return()
endif()
file(READ ${three_dir}/package.json three_package)
string(JSON THREE_VERSION GET "${three_package}" version)
set(QUADCLOUD_THREE_VERSION ${THREE_VERSION} PARENT_SCOPE)
set(vendor three-${THREE_VERSION})

set(web_outputs)
function(web_copy from to)
  add_custom_command(OUTPUT ${web_out}/${to}
    COMMAND ${CMAKE_COMMAND} -E copy_if_different ${from} ${web_out}/${to}
    DEPENDS ${from} VERBATIM)
  set(web_outputs ${web_outputs} ${web_out}/${to} PARENT_SCOPE)
endfunction()

file(GLOB_RECURSE app_files CONFIGURE_DEPENDS RELATIVE ${CMAKE_CURRENT_SOURCE_DIR}/app ${CMAKE_CURRENT_SOURCE_DIR}/app/*)
foreach(f ${app_files})
  web_copy(${CMAKE_CURRENT_SOURCE_DIR}/app/${f} app/${f})
endforeach()
foreach(f build/three.module.js build/three.core.js
          examples/jsm/loaders/DRACOLoader.js examples/jsm/controls/OrbitControls.js
          examples/jsm/libs/draco/draco_decoder.wasm examples/jsm/libs/draco/draco_wasm_wrapper.js
          examples/jsm/libs/draco/draco_decoder.js LICENSE)
  web_copy(${three_dir}/${f} vendor/${vendor}/${f})
endforeach()
configure_file(index.html.in ${web_out}/index.html @ONLY)
add_custom_target(web ALL DEPENDS ${web_outputs})
install(DIRECTORY ${web_out}/ DESTINATION share/quadcloud/web)
