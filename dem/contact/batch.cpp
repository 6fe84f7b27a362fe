#include "dem/contact/batch.h"

#include <cstdlib>
#include <cstring>
#include <initializer_list>

namespace spreadlab::dem::contact {

namespace {

// One entry point per instruction set: the same source, compiled for wider vectors. The
// operations are the same correctly rounded IEEE ones in the same order (no contraction into
// fused multiply-adds: -ffp-contract=off), so every variant gives the same bits.
template <bool kAdhesion, bool kRolling>
void EvaluateBase(const BatchLaw& law, Batch& b) {
  EvaluateBatch<kAdhesion, kRolling>(law, b);
}
#if defined(__x86_64__)
template <bool kAdhesion, bool kRolling>
[[gnu::target("arch=x86-64-v3")]] void EvaluateV3(const BatchLaw& law, Batch& b) {
  EvaluateBatch<kAdhesion, kRolling>(law, b);
}
template <bool kAdhesion, bool kRolling>
[[gnu::target("arch=x86-64-v4")]] void EvaluateV4(const BatchLaw& law, Batch& b) {
  EvaluateBatch<kAdhesion, kRolling>(law, b);
}
#endif

template <bool kAdhesion, bool kRolling>
void Dispatch(BatchIsa isa, const BatchLaw& law, Batch& b) {
#if defined(__x86_64__)
  if (isa == BatchIsa::kV4) return EvaluateV4<kAdhesion, kRolling>(law, b);
  if (isa == BatchIsa::kV3) return EvaluateV3<kAdhesion, kRolling>(law, b);
#endif
  (void)isa;
  EvaluateBase<kAdhesion, kRolling>(law, b);
}

}  // namespace

bool BatchIsaAvailable(BatchIsa isa) {
#if defined(__x86_64__)
  __builtin_cpu_init();
#if defined(__clang__)
  // Clang's builtin knows features, not levels: the ones of each level this code's
  // vectorised arithmetic uses (every CPU with them has the level's others).
  const bool v3 = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") &&
                  __builtin_cpu_supports("bmi") && __builtin_cpu_supports("bmi2");
  const bool v4 = v3 && __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
                  __builtin_cpu_supports("avx512cd") && __builtin_cpu_supports("avx512dq") &&
                  __builtin_cpu_supports("avx512vl");
#else
  const bool v3 = __builtin_cpu_supports("x86-64-v3");
  const bool v4 = __builtin_cpu_supports("x86-64-v4");
#endif
  if (isa == BatchIsa::kV4) return v4;
  if (isa == BatchIsa::kV3) return v3;
#endif
  return isa == BatchIsa::kBase;
}

BatchIsa BestBatchIsa() {
  // SPREADLAB_DEM_ISA=base|v3|v4 narrows the choice (for benchmarks and tests).
  const char* want = std::getenv("SPREADLAB_DEM_ISA");
  for (BatchIsa isa : {BatchIsa::kV4, BatchIsa::kV3}) {
    if (want && std::strcmp(want, BatchIsaName(isa)) != 0) continue;
    if (BatchIsaAvailable(isa)) return isa;
  }
  return BatchIsa::kBase;
}

const char* BatchIsaName(BatchIsa isa) {
  switch (isa) {
    case BatchIsa::kV4:
      return "v4";
    case BatchIsa::kV3:
      return "v3";
    case BatchIsa::kBase:
      break;
  }
  return "base";
}

void Evaluate(BatchIsa isa, bool adhesion, bool rolling, const BatchLaw& law, Batch& b) {
  if (adhesion && rolling)
    Dispatch<true, true>(isa, law, b);
  else if (adhesion)
    Dispatch<true, false>(isa, law, b);
  else if (rolling)
    Dispatch<false, true>(isa, law, b);
  else
    Dispatch<false, false>(isa, law, b);
}

}  // namespace spreadlab::dem::contact
