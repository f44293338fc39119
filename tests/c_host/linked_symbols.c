/*
 * linked_symbols.c: the three native FMUs linked into one program, for the C loop.
 *
 * Each FMU's sources/ are compiled with -DFMI2_FUNCTION_PREFIX=<Model>_ (the standard's way
 * to link source FMUs), partially linked into one object, and every symbol but the
 * prefixed fmi2 functions made local (objcopy --keep-global-symbol): the three FMUs'
 * internal functions (fmu_new, model_step, la_expm, ...) no longer meet. racfmu's C loop,
 * compiled with -DRACLOOP_LINKED, asks racloop_linked_symbol() for each function instead of
 * dlsym. Used by tests/test_platforms.py.
 */
#include <stddef.h>
#include <string.h>

#include "fmi2FunctionTypes.h"

#define DECLARE(P)                                                          \
    extern fmi2InstantiateTYPE P##_fmi2Instantiate;                         \
    extern fmi2FreeInstanceTYPE P##_fmi2FreeInstance;                       \
    extern fmi2SetupExperimentTYPE P##_fmi2SetupExperiment;                 \
    extern fmi2EnterInitializationModeTYPE P##_fmi2EnterInitializationMode; \
    extern fmi2ExitInitializationModeTYPE P##_fmi2ExitInitializationMode;   \
    extern fmi2ResetTYPE P##_fmi2Reset;                                     \
    extern fmi2TerminateTYPE P##_fmi2Terminate;                             \
    extern fmi2GetRealTYPE P##_fmi2GetReal;                                 \
    extern fmi2GetIntegerTYPE P##_fmi2GetInteger;                           \
    extern fmi2GetBooleanTYPE P##_fmi2GetBoolean;                           \
    extern fmi2SetRealTYPE P##_fmi2SetReal;                                 \
    extern fmi2SetIntegerTYPE P##_fmi2SetInteger;                           \
    extern fmi2SetBooleanTYPE P##_fmi2SetBoolean;                           \
    extern fmi2DoStepTYPE P##_fmi2DoStep;                                   \
    extern fmi2GetBooleanStatusTYPE P##_fmi2GetBooleanStatus;               \
    extern fmi2GetFMUstateTYPE P##_fmi2GetFMUstate;                         \
    extern fmi2SetFMUstateTYPE P##_fmi2SetFMUstate;                         \
    extern fmi2FreeFMUstateTYPE P##_fmi2FreeFMUstate;                       \
    extern fmi2SerializedFMUstateSizeTYPE P##_fmi2SerializedFMUstateSize;   \
    extern fmi2SerializeFMUstateTYPE P##_fmi2SerializeFMUstate;             \
    extern fmi2DeSerializeFMUstateTYPE P##_fmi2DeSerializeFMUstate;

#define ROW(P, name) {#P, #name, (void *)P##_##name}
#define ROWS(P)                                                                                \
    ROW(P, fmi2Instantiate), ROW(P, fmi2FreeInstance), ROW(P, fmi2SetupExperiment),            \
        ROW(P, fmi2EnterInitializationMode), ROW(P, fmi2ExitInitializationMode),               \
        ROW(P, fmi2Reset), ROW(P, fmi2Terminate), ROW(P, fmi2GetReal), ROW(P, fmi2GetInteger), \
        ROW(P, fmi2GetBoolean), ROW(P, fmi2SetReal), ROW(P, fmi2SetInteger),                   \
        ROW(P, fmi2SetBoolean), ROW(P, fmi2DoStep), ROW(P, fmi2GetBooleanStatus),              \
        ROW(P, fmi2GetFMUstate), ROW(P, fmi2SetFMUstate), ROW(P, fmi2FreeFMUstate),            \
        ROW(P, fmi2SerializedFMUstateSize), ROW(P, fmi2SerializeFMUstate),                     \
        ROW(P, fmi2DeSerializeFMUstate)

DECLARE(PitchCommand)
DECLARE(RobustAdaptiveController)
DECLARE(AircraftShortPeriod)

static const struct {
    const char *model, *name;
    void *fn;
} TABLE[] = {ROWS(PitchCommand), ROWS(RobustAdaptiveController), ROWS(AircraftShortPeriod)};

void *racloop_linked_symbol(const char *model, const char *name);

void *racloop_linked_symbol(const char *model, const char *name)
{
    for (size_t i = 0; i < sizeof TABLE / sizeof TABLE[0]; i++)
        if (strcmp(TABLE[i].model, model) == 0 && strcmp(TABLE[i].name, name) == 0)
            return TABLE[i].fn;
    return NULL;
}
