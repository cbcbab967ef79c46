// glslang's own one-pass compile (preprocessor and parser together, as
// glslangValidator runs it), with the C include callbacks, for cffi.
//
// The C interface of glslang 13.1.1 offers only glslang_shader_preprocess
// followed by glslang_shader_parse, and the latter parses the preprocessed
// text again: a pragma, a string escape or an error line comes out of the
// second pass different from the source. hs_shader_parse runs
// TShader::parse on the shader's own strings instead.
#include <glslang/Include/glslang_c_interface.h>
#include <glslang/Public/ShaderLang.h>
#include <string>

static_assert(int(GLSLANG_MSG_SPV_RULES_BIT) == int(EShMsgSpvRules), "");
static_assert(int(GLSLANG_MSG_VULKAN_RULES_BIT) == int(EShMsgVulkanRules), "");
static_assert(int(GLSLANG_MSG_DEBUG_INFO_BIT) == int(EShMsgDebugInfo), "");
static_assert(int(GLSLANG_NO_PROFILE) == int(ENoProfile), "");

namespace {

// The first member of glslang's glslang_shader_s (glslang_c_interface.cpp of
// the pinned release) is the TShader it wraps.
struct ShaderHead {
    glslang::TShader* shader;
};

class CallbackIncluder : public glslang::TShader::Includer {
public:
    CallbackIncluder(const glsl_include_callbacks_t& callbacks, void* context)
        : callbacks_(callbacks), context_(context) {}

    IncludeResult* includeSystem(const char* header, const char* includer, size_t depth) override {
        if (!callbacks_.include_system) return nullptr;
        return wrap(callbacks_.include_system(context_, header, includer, depth));
    }

    IncludeResult* includeLocal(const char* header, const char* includer, size_t depth) override {
        if (!callbacks_.include_local) return nullptr;
        return wrap(callbacks_.include_local(context_, header, includer, depth));
    }

    void releaseInclude(IncludeResult* result) override {
        if (result == nullptr) return;
        if (callbacks_.free_include_result)
            callbacks_.free_include_result(context_, static_cast<glsl_include_result_t*>(result->userData));
        delete result;
    }

private:
    static IncludeResult* wrap(glsl_include_result_t* r) {
        if (r == nullptr) return nullptr;
        return new IncludeResult(std::string(r->header_name), r->header_data, r->header_length, r);
    }

    glsl_include_callbacks_t callbacks_;
    void* context_;
};

}  // namespace

extern "C" int hs_shader_parse(glslang_shader_t* shader, const glslang_input_t* input) {
    glslang::TShader* s = reinterpret_cast<ShaderHead*>(shader)->shader;
    CallbackIncluder includer(input->callbacks, input->callbacks_ctx);
    return s->parse(reinterpret_cast<const TBuiltInResource*>(input->resource), input->default_version,
                    static_cast<EProfile>(input->default_profile), input->force_default_version_and_profile != 0,
                    input->forward_compatible != 0, static_cast<EShMessages>(input->messages), includer);
}
