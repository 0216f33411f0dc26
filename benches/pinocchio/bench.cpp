// Pinocchio's side of benches/model_vs_pinocchio.sh: times rnea, crba and the tool-frame
// Jacobian on a model saved by benches/pinocchio/model.py (a URDF reduced to the chain cangate
// models), with the states and the method of
// benches/model.rs ("vs_pinocchio" benches): 256 states (q, v, a) drawn with splitmix64 in
// [-1, 1), then the median over 7 rounds of 200 000 calls, state k = call index mod 256.
//
// Usage: bench MODEL.txt TOOL_FRAME   (MODEL.txt: Model::saveToText's format)
// Prints one line per algorithm: `<name> <median ns per call>`.
// Built by benches/model_vs_pinocchio.sh against the `pin` wheel's headers and libraries.

#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/multibody.hpp>
#include <pinocchio/serialization.hpp>

#include <algorithm>
#include <array>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <vector>

namespace {

constexpr int kStates = 256;
constexpr int kRounds = 7;
constexpr int kCalls = 200000;

// splitmix64; the same generator and seed as benches/model.rs.
struct SplitMix {
  std::uint64_t s;
  std::uint64_t next() {
    s += 0x9E3779B97F4A7C15ULL;
    std::uint64_t z = s;
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
  }
  // Uniform in [-1, 1): the top 53 bits as a fraction.
  double uniform() { return static_cast<double>(next() >> 11) * 0x1.0p-52 - 1.0; }
};

template <class F>
double median_ns(F &&call) {
  std::array<double, kRounds> per_call{};
  for (double &r : per_call) {
    const auto t0 = std::chrono::steady_clock::now();
    for (int i = 0; i < kCalls; ++i) call(i % kStates);
    const auto t1 = std::chrono::steady_clock::now();
    r = std::chrono::duration<double, std::nano>(t1 - t0).count() / kCalls;
  }
  std::sort(per_call.begin(), per_call.end());
  return per_call[kRounds / 2];
}

}  // namespace

int main(int argc, char **argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: %s MODEL.txt TOOL_FRAME\n", argv[0]);
    return 2;
  }
  pinocchio::Model model;
  model.loadFromText(argv[1]);
  if (!model.existFrame(argv[2])) {
    std::fprintf(stderr, "no frame %s\n", argv[2]);
    return 2;
  }
  const auto tool = model.getFrameId(argv[2]);
  pinocchio::Data data(model);

  SplitMix rng{1};
  std::vector<Eigen::VectorXd> qs, vs, as;
  for (int k = 0; k < kStates; ++k) {
    Eigen::VectorXd q(model.nq), v(model.nv), a(model.nv);
    for (int i = 0; i < model.nq; ++i) q[i] = rng.uniform();
    for (int i = 0; i < model.nv; ++i) v[i] = rng.uniform();
    for (int i = 0; i < model.nv; ++i) a[i] = rng.uniform();
    qs.push_back(q);
    vs.push_back(v);
    as.push_back(a);
  }
  Eigen::Matrix<double, 6, Eigen::Dynamic> jac(6, model.nv);
  double sink = 0.0;
  const double rnea = median_ns([&](int k) {
    pinocchio::rnea(model, data, qs[k], vs[k], as[k]);
    sink += data.tau[0];
  });
  const double crba = median_ns([&](int k) {
    pinocchio::crba(model, data, qs[k]);
    sink += data.M(0, model.nv - 1);
  });
  const double jacobian = median_ns([&](int k) {
    jac.setZero();
    pinocchio::computeFrameJacobian(model, data, qs[k], tool, pinocchio::LOCAL_WORLD_ALIGNED,
                                    jac);
    sink += jac(0, 0);
  });
  std::printf("dof %d\nrnea %.1f\ncrba %.1f\njacobian %.1f\n", model.nv, rnea, crba, jacobian);
  std::fprintf(stderr, "(sink %g)\n", sink);
  return 0;
}
