/* The part of SPIRV-Tools' C API (libspirv.h) that validation needs, as cffi
 * declarations: compiled into the bindings (ffibuild.py) and parsed at run
 * time only for the newer SPIRV-Tools that vulkan1.4 builds load
 * (spirv_tools.py). */
typedef struct spv_position_t { size_t line; size_t column; size_t index; } spv_position_t;
typedef struct spv_diagnostic_t { spv_position_t position; char* error; bool isTextSource; } spv_diagnostic_t;
typedef spv_diagnostic_t* spv_diagnostic;
typedef struct spv_context_t spv_context_t;
spv_context_t* spvContextCreate(int env);
typedef struct spv_const_binary_t { const uint32_t* code; const size_t wordCount; } spv_const_binary_t;
typedef struct spv_validator_options_t spv_validator_options_t;
spv_validator_options_t* spvValidatorOptionsCreate(void);
void spvValidatorOptionsSetScalarBlockLayout(spv_validator_options_t* options, bool val);
int spvValidateWithOptions(const spv_context_t* context, const spv_validator_options_t* options,
                           const spv_const_binary_t* binary, spv_diagnostic* diagnostic);
void spvDiagnosticDestroy(spv_diagnostic diagnostic);
