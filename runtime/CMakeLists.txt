add_library(loom_runtime STATIC threads.cpp tbb_parallel.cpp windows.cpp
  train/trainer.cpp obs_feed.cpp policy_runner.cpp pusht_eval.cpp)
target_link_libraries(loom_runtime PUBLIC loom_common loom_graph loom_models loom_envs TBB::tbb PRIVATE loom_warnings)
