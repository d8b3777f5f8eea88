# loom_envs: the batched env contract and the envs. The dataset formats are a library of their
# own (dataset/, loom_dataset), so the envs link no HDF5.
add_subdirectory(dataset)

add_library(loom_envs STATIC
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
  PRIVATE nlohmann_json::nlohmann_json opencv_core opencv_imgproc opencv_videoio
          loom_warnings)

add_subdirectory(cloth)
target_link_libraries(loom_envs PUBLIC loom_cloth)
