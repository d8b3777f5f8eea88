# loom_envs: the batched env contract, the envs, and the dataset formats.
add_library(loom_envs STATIC
  # datasets
  dataset/zarr.cpp
  dataset/numpy_random.cpp
  dataset/subsets.cpp
  dataset/episode.cpp
  dataset/hdf5_util.cpp
  dataset/hdf5_dataset.cpp
  dataset/zarr_import.cpp
  # PushT
  pusht/numpy_random.cpp
  pusht/pusht.cpp
  pusht/pusht_reward.cpp
  pusht/pusht_contacts.cpp
  pusht/pusht_render.cpp
  pusht/pusht_config.cpp
  # shared
  video.cpp
)
# PushT reproduces the reference's float64 arithmetic operation by operation, and pygame's
# anti-aliased contact marks are float blends: no FMA contraction (-march=native would add it).
set_source_files_properties(pusht/numpy_random.cpp pusht/pusht.cpp pusht/pusht_reward.cpp pusht/pusht_render.cpp
                            PROPERTIES COMPILE_OPTIONS "-ffp-contract=off")
target_link_libraries(loom_envs
  PUBLIC loom_common Chipmunk::chipmunk
  PRIVATE Blosc::blosc hdf5::hdf5 nlohmann_json::nlohmann_json opencv_core opencv_imgproc opencv_videoio
          loom_warnings)

add_subdirectory(cloth)
target_link_libraries(loom_envs PUBLIC loom_cloth)
