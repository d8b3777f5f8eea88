# runtime/: the scheduling core at the top (thread limit, the oneTBB Parallel, the env pool), and
# below it one library per concern, each depending only on the ones before it:
#   data (named fields, windows, observation feeding) <- task (adapters) <- eval (policy runner,
#   rollouts) <- train (training step, loop, run directory, periodic eval) <- study; dist (the job's
#   processes and collectives) is used by eval and train.
add_library(loom_runtime_core STATIC threads.cpp tbb_parallel.cpp)
target_link_libraries(loom_runtime_core PUBLIC loom_common loom_graph loom_envs TBB::tbb PRIVATE loom_warnings)

add_library(loom_runtime_data STATIC data/field_batch.cpp data/windows.cpp data/obs_feed.cpp data/normalizers.cpp)
target_link_libraries(loom_runtime_data PUBLIC loom_runtime_core loom_models loom_dataset PRIVATE loom_warnings)

add_library(loom_runtime_task STATIC task/task.cpp task/task_pusht.cpp task/task_clothfold.cpp)
target_link_libraries(loom_runtime_task PUBLIC loom_runtime_data PRIVATE loom_warnings)

# The job's processes and loom's deterministic collectives (MPI when built with it: issue 27).
add_library(loom_runtime_dist STATIC dist/communicator.cpp)
target_link_libraries(loom_runtime_dist PUBLIC loom_common PRIVATE loom_warnings)
if(MPI_C_FOUND)
  target_link_libraries(loom_runtime_dist PRIVATE MPI::MPI_C)
  target_compile_definitions(loom_runtime_dist PRIVATE LOOM_HAVE_MPI)
endif()

add_library(loom_runtime_eval STATIC eval/policy_runner.cpp eval/rollout.cpp)
target_link_libraries(loom_runtime_eval PUBLIC loom_runtime_task loom_runtime_dist PRIVATE loom_warnings)

add_library(loom_runtime_train STATIC train/train_config.cpp train/train_step.cpp train/run_dir.cpp train/training_data.cpp
  train/periodic_eval.cpp train/trainer.cpp train/run_config.cpp)
target_link_libraries(loom_runtime_train PUBLIC loom_runtime_eval loom_runtime_dist PRIVATE loom_warnings)

add_library(loom_runtime_study STATIC study/study.cpp study/study_report.cpp)
target_link_libraries(loom_runtime_study PUBLIC loom_runtime_train PRIVATE loom_warnings)

# Everything above, for the CLI and the tests.
add_library(loom_runtime INTERFACE)
target_link_libraries(loom_runtime INTERFACE loom_runtime_study)
