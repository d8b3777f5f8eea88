add_library(loom_runtime STATIC threads.cpp tbb_parallel.cpp windows.cpp
  train/trainer.cpp train/train_config.cpp train/periodic_eval.cpp train/run_config.cpp obs_feed.cpp policy_runner.cpp pusht_eval.cpp
  study/study.cpp study/study_report.cpp)
target_link_libraries(loom_runtime PUBLIC loom_common loom_graph loom_models loom_envs TBB::tbb PRIVATE loom_warnings)
