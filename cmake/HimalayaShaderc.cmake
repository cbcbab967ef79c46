# HimalayaShaderc.cmake: compile a shader tree with himalaya-shaderc from CMake.
#
#   include(HimalayaShaderc)
#   himalaya_add_shaders(<target> SRC <folder> OUT <folder>
#                        [ALL] [CACHE_DIR <folder>] [INCLUDE <folder>...] [DEFINES NAME[=VALUE]...]
#                        [OPTIONS <extra build options>...] [EXECUTABLE <path>])
#
# One custom command per tree: himalaya-shaderc decides which shaders to
# compile (its content-hash cache and build index), and tells the build tool
# what the tree depends on through OUT/manifest.json.d (every source, include
# and searched folder). Its output is a stamp touched after every successful
# build, so make and ninja both settle: a no-op build runs nothing, a header
# edit runs it once. Outputs of deleted shaders are removed by the tool.
#
# SRC is relative to the current source folder, OUT to the current binary
# folder. <target>'s property HIMALAYA_SHADERC_MANIFEST names OUT/manifest.json,
# for steps that consume the outputs (add it to their DEPENDS with <target>).
# EXECUTABLE defaults to the cache variable HIMALAYA_SHADERC_EXECUTABLE, else
# himalaya-shaderc found on the PATH.

# (not cmake_minimum_required: a module must leave the including project's policies alone)
if(CMAKE_VERSION VERSION_LESS 3.20)
  message(FATAL_ERROR "HimalayaShaderc.cmake needs CMake 3.20 or newer (DEPFILE under the Makefile generators)")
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
  set(stamp "${CMAKE_CURRENT_BINARY_DIR}/${target}.himalaya-shaderc.stamp")
  set(args build "${src}" -o "${out}" --depfile --stamp "${stamp}" -q)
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
  add_custom_command(
    OUTPUT "${stamp}"
    BYPRODUCTS "${out}/manifest.json"
    COMMAND "${exe}" ${args}
    DEPFILE "${out}/manifest.json.d"
    COMMENT "himalaya-shaderc: ${ARG_SRC}"
    VERBATIM)
  if(ARG_ALL)
    add_custom_target(${target} ALL DEPENDS "${stamp}")
  else()
    add_custom_target(${target} DEPENDS "${stamp}")
  endif()
  set_property(TARGET ${target} PROPERTY HIMALAYA_SHADERC_MANIFEST "${out}/manifest.json")
  set_property(TARGET ${target} PROPERTY HIMALAYA_SHADERC_STAMP "${stamp}")
endfunction()
