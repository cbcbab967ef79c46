// Performance passes of SPIRV-Tools, exported with a C ABI for cffi.
#include <spirv-tools/optimizer.hpp>
#include <cstring>
#include <string>
#include <vector>
extern "C" int hs_optimize(int env, int size_passes, const uint32_t* words, size_t n,
                           uint32_t** out, size_t* out_n, char* err, size_t err_len) {
  spvtools::Optimizer opt(static_cast<spv_target_env>(env));
  std::string msgs;
  opt.SetMessageConsumer([&](spv_message_level_t, const char*, const spv_position_t& p, const char* m) {
    msgs += m; msgs += "\n"; });
  if (size_passes) opt.RegisterSizePasses(); else opt.RegisterPerformancePasses();
  std::vector<uint32_t> result;
  // Validation is ours, after optimisation, with scalar block layout
  // allowed (a device feature, checked by `pipelines`, not by the build).
  spvtools::ValidatorOptions vopts;
  if (!opt.Run(words, n, &result, vopts, /*skip_validation=*/true)) {
    if (err_len) { std::strncpy(err, msgs.c_str(), err_len - 1); err[err_len - 1] = 0; }
    return 0;
  }
  *out = static_cast<uint32_t*>(std::malloc(result.size() * 4));
  std::memcpy(*out, result.data(), result.size() * 4);
  *out_n = result.size();
  return 1;
}
extern "C" void hs_free(void* p) { std::free(p); }
