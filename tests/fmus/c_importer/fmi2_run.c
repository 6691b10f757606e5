/*
 * A minimal FMI 2.0 Co-Simulation importer, as FMI tools written in C load an FMU:
 * dlopen the binary, instantiate, set up, initialise (with Real start values), step at a
 * fixed size reading Real outputs, terminate, free, dlclose, exit.
 *
 *   fmi2_run BINARY.so RESOURCE_URI GUID STOP STEP "vr=value,..." "vr,vr,..."
 *
 * Prints one line per communication point: the time, then the outputs (%.17g, so that
 * a reader gets the doubles back exactly). Exit status 0 only if every call returned
 * fmi2OK and the library unloaded.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env;
    va_list args;
    va_start(args, message);
    fprintf(stderr, "[%d] %s %s: ", (int)status, instance ? instance : "",
            category ? category : "");
    vfprintf(stderr, message ? message : "", args);
    fputc('\n', stderr);
    va_end(args);
}

#define LOAD(type, name)                                                  \
    type name = (type)dlsym(library, #name);                              \
    if (!name) {                                                          \
        fprintf(stderr, "missing %s: %s\n", #name, dlerror());            \
        return 2;                                                         \
    }
#define CHECK(call)                                                       \
    if ((call) != fmi2OK) {                                               \
        fprintf(stderr, "%s failed\n", #call);                            \
        return 3;                                                         \
    }

static size_t parse_refs(const char *text, fmi2ValueReference *refs, fmi2Real *values)
{
    size_t count = 0;
    char *copy = strdup(text), *save = NULL;
    for (char *item = strtok_r(copy, ",", &save); item; item = strtok_r(NULL, ",", &save)) {
        char *equals = strchr(item, '=');
        refs[count] = (fmi2ValueReference)strtoul(item, NULL, 10);
        if (values)
            values[count] = equals ? strtod(equals + 1, NULL) : 0.0;
        count++;
    }
    free(copy);
    return count;
}

int main(int argc, char **argv)
{
    if (argc != 8) {
        fprintf(stderr, "usage: %s BINARY URI GUID STOP STEP STARTS OUTPUTS\n", argv[0]);
        return 1;
    }
    void *library = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!library) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 2;
    }
    LOAD(fmi2InstantiateTYPE *, fmi2Instantiate)
    LOAD(fmi2SetupExperimentTYPE *, fmi2SetupExperiment)
    LOAD(fmi2EnterInitializationModeTYPE *, fmi2EnterInitializationMode)
    LOAD(fmi2ExitInitializationModeTYPE *, fmi2ExitInitializationMode)
    LOAD(fmi2SetRealTYPE *, fmi2SetReal)
    LOAD(fmi2GetRealTYPE *, fmi2GetReal)
    LOAD(fmi2DoStepTYPE *, fmi2DoStep)
    LOAD(fmi2TerminateTYPE *, fmi2Terminate)
    LOAD(fmi2FreeInstanceTYPE *, fmi2FreeInstance)

    double stop = strtod(argv[4], NULL), step = strtod(argv[5], NULL);
    fmi2ValueReference starts[512], outputs[512];
    fmi2Real start_values[512], values[512];
    size_t n_starts = strlen(argv[6]) ? parse_refs(argv[6], starts, start_values) : 0;
    size_t n_outputs = parse_refs(argv[7], outputs, NULL);

    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("instance", fmi2CoSimulation, argv[3], argv[2],
                                      &callbacks, fmi2False, fmi2False);
    if (!c) {
        fprintf(stderr, "fmi2Instantiate returned NULL\n");
        return 3;
    }
    CHECK(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2True, stop))
    CHECK(fmi2EnterInitializationMode(c))
    if (n_starts)
        CHECK(fmi2SetReal(c, starts, n_starts, start_values))
    CHECK(fmi2ExitInitializationMode(c))
    long steps = (long)(stop / step + 0.5);
    for (long n = 0; n <= steps; n++) {
        CHECK(fmi2GetReal(c, outputs, n_outputs, values))
        printf("%.17g", n * step);
        for (size_t i = 0; i < n_outputs; i++)
            printf(" %.17g", values[i]);
        printf("\n");
        if (n < steps) /* communication points n * STEP, as FMPy's */
            CHECK(fmi2DoStep(c, n * step, (n + 1) * step - n * step, fmi2True))
    }
    CHECK(fmi2Terminate(c))
    fmi2FreeInstance(c);
    if (dlclose(library) != 0) {
        fprintf(stderr, "dlclose: %s\n", dlerror());
        return 4;
    }
    fflush(stdout);
    return 0;
}
