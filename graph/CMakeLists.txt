add_library(loom_graph STATIC graph.cpp autodiff.cpp planner.cpp param_store.cpp program.cpp optim.cpp safetensors.cpp checkpoint.cpp)
target_link_libraries(loom_graph PUBLIC loom_common PRIVATE nlohmann_json::nlohmann_json loom_warnings)
# optim.cpp's update loops vectorize only without errno handling for sqrt (results are identical:
# sqrt is correctly rounded); kept to this file so no other kernel's code changes.
set_source_files_properties(optim.cpp PROPERTIES COMPILE_OPTIONS -fno-math-errno)
