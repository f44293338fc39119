/*
 * fmil_host.c: an FMI host built on FMI Library (FMIL), the importer behind many FMI tools.
 *
 *     fmil_host FMU UNZIPDIR [STEPS]
 *
 * Parses the FMU with FMIL's log at its most verbose level (jm_log_level_all), then runs it
 * alone as a co-simulation FMU (FMI 2.0 or 3.0): instantiate, initialize at the default
 * experiment's start, STEPS steps of its step size (default 1000) reading every Real /
 * Float64 variable at each communication point, terminate, free. Every message that FMIL
 * or the FMU logs at warning level or above is printed and counted; the last line is
 * "fmil_host: N warnings, M errors" and the exit code is 0 only when both are 0.
 *
 * Written for racfmu's tests (tests/test_standard_tools.py); links FMIL statically.
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmilib.h"

static int warnings = 0, errors = 0;

static void count(int level, const char *who, const char *msg)
{
    if (level <= jm_log_level_error) {
        errors++;
        printf("[FMIL %s ERROR] %s\n", who, msg);
    } else if (level == jm_log_level_warning) {
        warnings++;
        printf("[FMIL %s WARNING] %s\n", who, msg);
    }
}

static void importer_log(jm_callbacks *cb, jm_string module, jm_log_level_enu_t level,
                         jm_string message)
{
    (void)cb;
    count(level, module, message);
}

/* the FMU's own messages, by FMI status: warning (1), discard (2), error (3), fatal (4) */
static void fmu_status(int status, const char *msg)
{
    if (status == 1) {
        warnings++;
        printf("[FMU WARNING] %s\n", msg);
    } else if (status >= 2) {
        errors++;
        printf("[FMU STATUS %d] %s\n", status, msg);
    }
}

static void fmi2_logger(fmi2_component_environment_t env, fmi2_string_t name, fmi2_status_t status,
                        fmi2_string_t category, fmi2_string_t message, ...)
{
    char buf[4096];
    va_list ap;
    (void)env, (void)name, (void)category;
    va_start(ap, message);
    vsnprintf(buf, sizeof buf, message, ap);
    va_end(ap);
    fmu_status((int)status, buf);
}

static void fmi3_logger(fmi3_instance_environment_t env, fmi3_status_t status,
                        fmi3_string_t category, fmi3_string_t message)
{
    (void)env, (void)category;
    fmu_status((int)status, message);
}

static int bad(const char *call, int status)
{
    if (status != 0) {
        errors++;
        printf("[HOST ERROR] %s returned status %d\n", call, status);
        return 1;
    }
    return 0;
}

static void run2(fmi_import_context_t *ctx, const char *dir, int steps)
{
    fmi2_import_t *fmu = fmi2_import_parse_xml(ctx, dir, NULL);
    if (fmu == NULL) {
        errors++;
        return;
    }
    fmi2_callback_functions_t cbf = {fmi2_logger, calloc, free, NULL, NULL};
    if (fmi2_import_create_dllfmu(fmu, fmi2_fmu_kind_cs, &cbf) != jm_status_success) {
        errors++;
        fmi2_import_free(fmu);
        return;
    }
    fmi2_import_variable_list_t *vl = fmi2_import_get_variable_list(fmu, 0);
    size_t n = fmi2_import_get_variable_list_size(vl), nr = 0;
    fmi2_value_reference_t *vr = calloc(n + 1, sizeof *vr);
    double *val = calloc(n + 1, sizeof *val);
    for (size_t i = 0; i < n; i++) {
        fmi2_import_variable_t *v = fmi2_import_get_variable(vl, i);
        if (fmi2_import_get_variable_base_type(v) == fmi2_base_type_real)
            vr[nr++] = fmi2_import_get_variable_vr(v);
    }
    double t = fmi2_import_get_default_experiment_start(fmu);
    double h = fmi2_import_get_default_experiment_step(fmu);
    if (fmi2_import_instantiate(fmu, "fmil", fmi2_cosimulation, NULL, fmi2_false) !=
        jm_status_success) {
        errors++;
    } else {
        fmi2_import_set_debug_logging(fmu, fmi2_true, 0, NULL);
        if (!bad("fmi2SetupExperiment",
                 fmi2_import_setup_experiment(fmu, fmi2_false, 0.0, t, fmi2_false, 0.0)) &&
            !bad("fmi2EnterInitializationMode", fmi2_import_enter_initialization_mode(fmu)) &&
            !bad("fmi2ExitInitializationMode", fmi2_import_exit_initialization_mode(fmu))) {
            for (int k = 0; k <= steps; k++) {
                if (bad("fmi2GetReal", fmi2_import_get_real(fmu, vr, nr, val))) break;
                if (k == steps) break;
                if (bad("fmi2DoStep", fmi2_import_do_step(fmu, t + k * h, h, fmi2_true))) break;
            }
            bad("fmi2Terminate", fmi2_import_terminate(fmu));
        }
        fmi2_import_free_instance(fmu);
    }
    free(vr), free(val);
    fmi2_import_free_variable_list(vl);
    fmi2_import_destroy_dllfmu(fmu);
    fmi2_import_free(fmu);
}

static void run3(fmi_import_context_t *ctx, const char *dir, int steps)
{
    fmi3_import_t *fmu = fmi3_import_parse_xml(ctx, dir, NULL);
    if (fmu == NULL) {
        errors++;
        return;
    }
    if (fmi3_import_create_dllfmu(fmu, fmi3_fmu_kind_cs, NULL, fmi3_logger) != jm_status_success) {
        errors++;
        fmi3_import_free(fmu);
        return;
    }
    fmi3_import_variable_list_t *vl = fmi3_import_get_variable_list(fmu, 0);
    size_t n = fmi3_import_get_variable_list_size(vl), nr = 0;
    fmi3_value_reference_t *vr = calloc(n + 1, sizeof *vr);
    double *val = calloc(n + 1, sizeof *val);
    for (size_t i = 0; i < n; i++) { /* time (the independent variable) included */
        fmi3_import_variable_t *v = fmi3_import_get_variable(vl, i);
        if (fmi3_import_get_variable_base_type(v) == fmi3_base_type_float64)
            vr[nr++] = fmi3_import_get_variable_vr(v);
    }
    double t = fmi3_import_get_default_experiment_start(fmu);
    double h = fmi3_import_get_default_experiment_step_size(fmu);
    if (fmi3_import_instantiate_co_simulation(fmu, "fmil", NULL, fmi3_false, fmi3_true, fmi3_false,
                                              fmi3_false, NULL, 0, NULL) != jm_status_success) {
        errors++;
    } else {
        if (!bad("fmi3EnterInitializationMode",
                 fmi3_import_enter_initialization_mode(fmu, fmi3_false, 0.0, t, fmi3_false, 0.0)) &&
            !bad("fmi3ExitInitializationMode", fmi3_import_exit_initialization_mode(fmu))) {
            for (int k = 0; k <= steps; k++) {
                if (bad("fmi3GetFloat64", fmi3_import_get_float64(fmu, vr, nr, val, nr))) break;
                if (k == steps) break;
                fmi3_boolean_t event = 0, stop = 0, early = 0;
                double last = 0.0;
                if (bad("fmi3DoStep", fmi3_import_do_step(fmu, t + k * h, h, fmi3_true, &event,
                                                          &stop, &early, &last)))
                    break;
            }
            bad("fmi3Terminate", fmi3_import_terminate(fmu));
        }
        fmi3_import_free_instance(fmu);
    }
    free(vr), free(val);
    fmi3_import_free_variable_list(vl);
    fmi3_import_destroy_dllfmu(fmu);
    fmi3_import_free(fmu);
}

int main(int argc, char **argv)
{
    if (argc < 3) {
        fprintf(stderr, "usage: fmil_host FMU UNZIPDIR [STEPS]\n");
        return 2;
    }
    int steps = argc > 3 ? atoi(argv[3]) : 1000;
    jm_callbacks cb = {0};
    cb.malloc = malloc;
    cb.calloc = calloc;
    cb.realloc = realloc;
    cb.free = free;
    cb.logger = importer_log;
    cb.log_level = jm_log_level_all;
    cb.context = NULL;
    fmi_import_context_t *ctx = fmi_import_allocate_context(&cb);
    fmi_version_enu_t version = fmi_import_get_fmi_version(ctx, argv[1], argv[2]);
    if (version == fmi_version_2_0_enu)
        run2(ctx, argv[2], steps);
    else if (version == fmi_version_3_0_enu)
        run3(ctx, argv[2], steps);
    else {
        errors++;
        printf("[HOST ERROR] %s: not an FMI 2.0 or 3.0 FMU\n", argv[1]);
    }
    fmi_import_free_context(ctx);
    printf("fmil_host: %d warnings, %d errors\n", warnings, errors);
    return warnings || errors ? 1 : 0;
}
