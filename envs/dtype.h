// The element types of env observation fields and dataset arrays: float32 for everything numeric,
// uint8 for images (and any array whose values are bytes). One enum for both, so a field's type
// goes from an env's spec into a dataset without a mapping.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string_view>

namespace loom::envs {

enum class DType : std::uint8_t { f32, u8 };

inline std::string_view dtype_name(DType dtype) { return dtype == DType::f32 ? "float32" : "uint8"; }  // numpy's names
inline std::size_t      dtype_size(DType dtype) { return dtype == DType::f32 ? 4 : 1; }

}  // namespace loom::envs
