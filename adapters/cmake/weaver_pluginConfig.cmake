# CMake package of the weaver control-loop plugin, installed by adapters/install-plugin.sh.
# Relocatable: paths are taken from where this file lies (<prefix>/lib/cmake/weaver_plugin/).
#
#   find_package(weaver_plugin 0.1 REQUIRED)
#   target_link_libraries(my_loop PRIVATE weaver_plugin::cxx)             # C++17 + shared library
#   # C only: weaver_plugin::weaver_plugin; static: weaver_plugin::weaver_plugin_static
#   # (links pthread, dl, m too)
#
# Include <weaver_plugin.h> (C) or <weaver_plugin.hpp> (header-only C++17 RAII wrapper).
get_filename_component(_weaver_plugin_prefix "${CMAKE_CURRENT_LIST_DIR}/../../.." ABSOLUTE)

if(NOT TARGET weaver_plugin::weaver_plugin)
  add_library(weaver_plugin::weaver_plugin SHARED IMPORTED)
  set_target_properties(weaver_plugin::weaver_plugin PROPERTIES
    # The link-time name; binaries record the library's SONAME, libweaver_plugin.so.<C ABI>.
    IMPORTED_LOCATION "${_weaver_plugin_prefix}/lib/libweaver_plugin.so"
    INTERFACE_INCLUDE_DIRECTORIES "${_weaver_plugin_prefix}/include")
endif()

if(NOT TARGET weaver_plugin::weaver_plugin_static)
  add_library(weaver_plugin::weaver_plugin_static STATIC IMPORTED)
  set_target_properties(weaver_plugin::weaver_plugin_static PROPERTIES
    IMPORTED_LOCATION "${_weaver_plugin_prefix}/lib/libweaver_plugin.a"
    INTERFACE_INCLUDE_DIRECTORIES "${_weaver_plugin_prefix}/include"
    INTERFACE_LINK_LIBRARIES "pthread;dl;m")
endif()

# weaver_plugin.hpp needs C++17: this target adds the requirement to the shared library.
if(NOT TARGET weaver_plugin::cxx)
  add_library(weaver_plugin::cxx INTERFACE IMPORTED)
  set_target_properties(weaver_plugin::cxx PROPERTIES
    INTERFACE_LINK_LIBRARIES weaver_plugin::weaver_plugin
    INTERFACE_COMPILE_FEATURES cxx_std_17)
endif()

set(weaver_plugin_INCLUDE_DIRS "${_weaver_plugin_prefix}/include")
set(weaver_plugin_LIBRARIES weaver_plugin::weaver_plugin)
unset(_weaver_plugin_prefix)
