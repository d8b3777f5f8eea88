# loom_dataset: demonstrations in memory (episode.h), loom's HDF5 format, Diffusion Policy's Zarr
# source and its import, named subsets and DP's split (numpy's default_rng). Depends on the env
# field types (envs/dtype.h) only, not on any env.
add_library(loom_dataset STATIC
  zarr.cpp
  numpy_random.cpp
  subsets.cpp
  episode.cpp
  hdf5_util.cpp
  hdf5_chunks.cpp
  hdf5_dataset.cpp
  zarr_import.cpp
)
target_link_libraries(loom_dataset
  PUBLIC loom_common
  PRIVATE Blosc::blosc ZLIB::ZLIB hdf5::hdf5 nlohmann_json::nlohmann_json loom_warnings)
