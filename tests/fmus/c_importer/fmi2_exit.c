/*
 * An importer that leaves its FMU instance to its exit handlers, as OMSimulator does when a
 * script ends without delete(): dlopen, register an exit handler (before the FMU's own
 * exist), instantiate, initialise, one step, then return from main. The handler calls
 * fmi2Terminate and fmi2FreeInstance, after the FMU's exit handlers have run, and prints
 * their statuses.
 *
 *   fmi2_exit BINARY.so RESOURCE_URI GUID STEP
 *
 * Exit status 0 unless a call before main returns failed (or the process crashed).
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

#include "fmi2Functions.h"

static fmi2Component g_instance;
static fmi2TerminateTYPE *g_terminate;
static fmi2FreeInstanceTYPE *g_free;

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env;
    (void)instance;
    (void)category;
    va_list args;
    va_start(args, message);
    fprintf(stderr, "[%d] ", (int)status);
    vfprintf(stderr, message ? message : "", args);
    fputc('\n', stderr);
    va_end(args);
}

static void at_exit(void)
{
    fmi2Status status = g_terminate(g_instance);
    printf("fmi2Terminate at exit: %d\n", (int)status);
    g_free(g_instance);
    printf("fmi2FreeInstance at exit: done\n");
    fflush(stdout);
}

int main(int argc, char **argv)
{
    if (argc != 5) {
        fprintf(stderr, "usage: %s BINARY RESOURCE_URI GUID STEP\n", argv[0]);
        return 1;
    }
    void *library = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!library) {
        fprintf(stderr, "%s\n", dlerror());
        return 2;
    }
    fmi2InstantiateTYPE *instantiate = (fmi2InstantiateTYPE *)dlsym(library, "fmi2Instantiate");
    fmi2SetupExperimentTYPE *setup = (fmi2SetupExperimentTYPE *)dlsym(library,
                                                                      "fmi2SetupExperiment");
    fmi2EnterInitializationModeTYPE *enter =
        (fmi2EnterInitializationModeTYPE *)dlsym(library, "fmi2EnterInitializationMode");
    fmi2ExitInitializationModeTYPE *leave =
        (fmi2ExitInitializationModeTYPE *)dlsym(library, "fmi2ExitInitializationMode");
    fmi2DoStepTYPE *step = (fmi2DoStepTYPE *)dlsym(library, "fmi2DoStep");
    g_terminate = (fmi2TerminateTYPE *)dlsym(library, "fmi2Terminate");
    g_free = (fmi2FreeInstanceTYPE *)dlsym(library, "fmi2FreeInstance");
    if (!instantiate || !setup || !enter || !leave || !step || !g_terminate || !g_free) {
        fprintf(stderr, "missing FMI 2.0 functions\n");
        return 2;
    }
    atexit(at_exit); /* before the FMU registers its own: so it runs after them */
    static const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    g_instance = instantiate("exit", fmi2CoSimulation, argv[3], argv[2], &callbacks,
                             fmi2False, fmi2False);
    double h = strtod(argv[4], NULL);
    if (!g_instance || setup(g_instance, fmi2False, 0.0, 0.0, fmi2False, 0.0) != fmi2OK ||
        enter(g_instance) != fmi2OK || leave(g_instance) != fmi2OK ||
        step(g_instance, 0.0, h, fmi2True) != fmi2OK) {
        fprintf(stderr, "the run failed before exit\n");
        return 3;
    }
    printf("stepped to %g s; leaving the instance to the exit handlers\n", h);
    fflush(stdout);
    return 0;
}
