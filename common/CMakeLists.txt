# The config presets (configs/**/*.json) are embedded in the library at build time, so `loom`
# finds them wherever it runs.
file(GLOB_RECURSE LOOM_CONFIG_FILES CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/configs/*.json)
set(LOOM_PRESETS_CPP ${CMAKE_CURRENT_BINARY_DIR}/embedded_configs.cpp)
add_custom_command(OUTPUT ${LOOM_PRESETS_CPP}
  COMMAND ${CMAKE_COMMAND} -DROOT=${PROJECT_SOURCE_DIR}/configs -DOUT=${LOOM_PRESETS_CPP}
          -P ${PROJECT_SOURCE_DIR}/cmake/EmbedConfigs.cmake
  DEPENDS ${LOOM_CONFIG_FILES} ${PROJECT_SOURCE_DIR}/cmake/EmbedConfigs.cmake
  COMMENT "Embedding configs/*.json")

add_library(loom_common STATIC error.cpp shared_data.cpp atomic_file.cpp config.cpp presets.cpp ${LOOM_PRESETS_CPP})
target_include_directories(loom_common PUBLIC ${PROJECT_SOURCE_DIR})
target_compile_definitions(loom_common PRIVATE LOOM_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
target_link_libraries(loom_common PUBLIC fmt::fmt nlohmann_json::nlohmann_json PRIVATE loom_warnings)
