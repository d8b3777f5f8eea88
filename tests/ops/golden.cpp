#include "tests/ops/golden.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <fstream>

#include "graph/program.h"
#include "ops/ops.h"

namespace loom::test {

nlohmann::json load_golden(const std::string& file) {
  const std::string path = std::string(LOOM_GOLDEN_DIR) + "/" + file;
  std::ifstream     in(path);
  if (!in) fail("golden fixture {} is missing; HINT: run /usr/bin/python3 tests/golden/make_golden.py tests/golden", path);
  nlohmann::json j = nlohmann::json::parse(in);
  if (j.value("magic", "") != "loom-golden-v1")
    fail("golden fixture {} has the wrong magic; HINT: rerun tests/golden/make_golden.py", path);
  return j["cases"];
}

namespace {
graph::Shape shape_of(const nlohmann::json& j) {
  graph::Shape s;
  for (const auto& d : j) s.push_back(d.get<std::int64_t>());
  return s;
}
void expect_close(std::span<const float> got, const nlohmann::json& want, float rel_tol, const std::string& what) {
  ASSERT_EQ(got.size(), want.size()) << what;
  float scale = 1.0f;
  for (const auto& v : want) scale = std::max(scale, std::fabs(v.get<float>()));
  for (std::size_t i = 0; i < got.size(); ++i)
    ASSERT_LE(std::fabs(got[i] - want[i].get<float>()), rel_tol * scale)
        << what << " element " << i << ": loom " << got[i] << ", torch " << want[i].get<float>();
}
}  // namespace

void check_golden(const std::string& case_name, const GoldenBuild& build, float rel_tol, const std::string& file) {
  const nlohmann::json c = load_golden(file).at(case_name);
  graph::Graph         g;
  std::map<std::string, graph::Tensor> x;
  for (const auto& [name, spec] : c["inputs"].items()) x[name] = g.input(name, shape_of(spec["shape"]));
  graph::Tensor out = build(x, c["attrs"]);
  ASSERT_EQ(out.shape(), shape_of(c["output"]["shape"])) << case_name;
  graph::Tensor              r    = g.input("r", out.shape());
  std::vector<graph::Tensor> wrt;
  std::vector<std::string>   names;
  for (const auto& [name, grad] : c["grads"].items()) {
    wrt.push_back(x.at(name));
    names.push_back(name);
  }
  std::vector<graph::Tensor> grads = wrt.empty() ? std::vector<graph::Tensor>{} : ops::gradients(ops::sum(ops::mul(out, r)), wrt);
  std::vector<graph::Tensor> outs{out};
  outs.insert(outs.end(), grads.begin(), grads.end());
  graph::ParamStore params;
  graph::Program    p(g, outs, params);
  for (const auto& [name, spec] : c["inputs"].items()) {
    auto dst = p.input(x.at(name));
    for (std::size_t i = 0; i < dst.size(); ++i) dst[i] = spec["data"][i].get<float>();
  }
  if (!grads.empty()) {
    auto rd = p.input(r);
    for (std::size_t i = 0; i < rd.size(); ++i) rd[i] = c["r"][i].get<float>();
  }
  p.run(graph::SerialParallel{});
  expect_close(p.value(out), c["output"]["data"], rel_tol, case_name + " output");
  for (std::size_t k = 0; k < grads.size(); ++k)
    expect_close(p.value(grads[k]), c["grads"][names[k]], rel_tol, case_name + " d/d" + names[k]);
}

}  // namespace loom::test
