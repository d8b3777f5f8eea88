add_library(loom_models STATIC cond_unet1d.cpp zoo.cpp diffusion/noise_scheduler.cpp normalizer.cpp
  policy/diffusion_policy.cpp policy/obs_encoder.cpp policy/encoders.cpp vision/resnet18_gn.cpp
  transformer/mlp.cpp transformer/transformer_layers.cpp transformer/transformer_encoder.cpp
  transformer/transformer_for_diffusion.cpp)
target_link_libraries(loom_models PUBLIC loom_ops loom_graph loom_common nlohmann_json::nlohmann_json PRIVATE loom_warnings)
