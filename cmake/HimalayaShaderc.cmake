# HimalayaShaderc.cmake: compile a shader tree with himalaya-shaderc from CMake.
#
#   include(HimalayaShaderc)
#   himalaya_add_shaders(<target> SRC <folder> OUT <folder>
#                        [ALL] [CACHE_DIR <folder>] [INCLUDE <folder>...] [DEFINES NAME[=VALUE]...]
#                        [OPTIONS <extra build options>...] [EXECUTABLE <path>])
#
# One custom target per tree that runs himalaya-shaderc on every build of it:
# the tool decides by content which shaders to compile (its build index and
# content-hash cache; a settled no-op costs it a stat per file), so no
# timestamp the build tool compares, such as that of a header restored with
# `cp -p`, can leave an output stale. The tool rewrites an output, and
# OUT/manifest.json, only when their bytes change, and removes the outputs of
# deleted shaders.
#
# SRC is relative to the current source folder, OUT to the current binary
# folder. <target>'s property HIMALAYA_SHADERC_MANIFEST names OUT/manifest.json
# (a BYPRODUCT of the target, so Ninja restats it): a step that consumes the
# outputs lists it in DEPENDS and adds <target> with add_dependencies, and
# then runs only when an output changed.
# EXECUTABLE defaults to the cache variable HIMALAYA_SHADERC_EXECUTABLE, else
# himalaya-shaderc found on the PATH.

# (not cmake_minimum_required: a module must leave the including project's policies alone)
if(CMAKE_VERSION VERSION_LESS 3.20)
  message(FATAL_ERROR "HimalayaShaderc.cmake needs CMake 3.20 or newer (cmake_path)")
endif()

function(himalaya_add_shaders target)
  cmake_parse_arguments(PARSE_ARGV 1 ARG "ALL" "SRC;OUT;CACHE_DIR;EXECUTABLE" "INCLUDE;DEFINES;OPTIONS")
  if(ARG_UNPARSED_ARGUMENTS)
    message(FATAL_ERROR "himalaya_add_shaders(${target}): unknown arguments ${ARG_UNPARSED_ARGUMENTS}")
  endif()
  if(NOT ARG_SRC OR NOT ARG_OUT)
    message(FATAL_ERROR "himalaya_add_shaders(${target}): SRC and OUT are required")
  endif()
  set(exe "${ARG_EXECUTABLE}")
  if(NOT exe)
    if(NOT HIMALAYA_SHADERC_EXECUTABLE)
      find_program(HIMALAYA_SHADERC_EXECUTABLE himalaya-shaderc REQUIRED)
    endif()
    set(exe "${HIMALAYA_SHADERC_EXECUTABLE}")
  endif()
  cmake_path(ABSOLUTE_PATH ARG_SRC BASE_DIRECTORY "${CMAKE_CURRENT_SOURCE_DIR}" NORMALIZE OUTPUT_VARIABLE src)
  cmake_path(ABSOLUTE_PATH ARG_OUT BASE_DIRECTORY "${CMAKE_CURRENT_BINARY_DIR}" NORMALIZE OUTPUT_VARIABLE out)
  set(args build "${src}" -o "${out}" -q)
  if(ARG_CACHE_DIR)
    cmake_path(ABSOLUTE_PATH ARG_CACHE_DIR BASE_DIRECTORY "${CMAKE_CURRENT_BINARY_DIR}" NORMALIZE
               OUTPUT_VARIABLE cache)
    list(APPEND args --cache-dir "${cache}")
  endif()
  foreach(inc IN LISTS ARG_INCLUDE)
    cmake_path(ABSOLUTE_PATH inc BASE_DIRECTORY "${CMAKE_CURRENT_SOURCE_DIR}" NORMALIZE OUTPUT_VARIABLE inc)
    list(APPEND args -I "${inc}")
  endforeach()
  foreach(def IN LISTS ARG_DEFINES)
    list(APPEND args -D "${def}")
  endforeach()
  list(APPEND args ${ARG_OPTIONS})
  set(all "")
  if(ARG_ALL)
    set(all ALL)
  endif()
  # A custom target is always out of date: its command runs on every build.
  add_custom_target(${target} ${all}
    COMMAND "${exe}" ${args}
    BYPRODUCTS "${out}/manifest.json"
    COMMENT "himalaya-shaderc: ${ARG_SRC}"
    VERBATIM)
  set_property(TARGET ${target} PROPERTY HIMALAYA_SHADERC_MANIFEST "${out}/manifest.json")
endfunction()
