// PyTorch golden fixtures (tests/golden/*.json, written by tests/golden/make_golden.py).
#pragma once

#include <nlohmann/json.hpp>

#include <functional>
#include <map>
#include <string>

#include "graph/graph.h"

namespace loom::test {

// Loads tests/golden/<file> and checks its magic; the failure names the script to rerun.
nlohmann::json load_golden(const std::string& file);

// Builds the op from the case's inputs (named as in the fixture), runs output and gradients with
// the fast kernels and compares them with PyTorch's to rel_tol * max(1, max |torch|).
using GoldenBuild = std::function<graph::Tensor(std::map<std::string, graph::Tensor>& x, const nlohmann::json& attrs)>;
void check_golden(const std::string& case_name, const GoldenBuild& build, float rel_tol = 1e-5f,
                  const std::string& file = "ops.json");

}  // namespace loom::test
