/*
 * An FMI 3.0 importer: dlopen, instantiate, initialise, one step, then return from main.
 * With "free" it calls fmi3Terminate, fmi3FreeInstance and dlclose first, as a tool does at
 * the end of a run; with "leave" nothing more is called (the instance is never freed); with
 * "atexit" an exit handler registered before the FMU's own (so it runs after them, as
 * OMSimulator's do when a script ends without delete()) calls fmi3Terminate and
 * fmi3FreeInstance and prints their statuses.
 *
 *   fmi3_exit BINARY.so RESOURCE_PATH TOKEN STEP free|leave|atexit
 *
 * Exit status 0 unless a call before main returns failed (or the process crashed).
 */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"

static fmi3Instance g_instance;
static fmi3TerminateTYPE *g_terminate;
static fmi3FreeInstanceTYPE *g_free;

static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                   fmi3String message)
{
    (void)env;
    fprintf(stderr, "[%d] %s: %s\n", (int)status, category ? category : "",
            message ? message : "");
}

static void at_exit(void)
{
    fmi3Status status = g_terminate(g_instance);
    printf("fmi3Terminate at exit: %d\n", (int)status);
    fflush(stdout);
    g_free(g_instance);
    printf("fmi3FreeInstance at exit: done\n");
    fflush(stdout);
}

int main(int argc, char **argv)
{
    if (argc != 6 || (strcmp(argv[5], "free") && strcmp(argv[5], "leave") &&
                      strcmp(argv[5], "atexit"))) {
        fprintf(stderr, "usage: %s BINARY RESOURCE_PATH TOKEN STEP free|leave|atexit\n",
                argv[0]);
        return 1;
    }
    void *library = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!library) {
        fprintf(stderr, "%s\n", dlerror());
        return 2;
    }
    fmi3InstantiateCoSimulationTYPE *instantiate =
        (fmi3InstantiateCoSimulationTYPE *)dlsym(library, "fmi3InstantiateCoSimulation");
    fmi3EnterInitializationModeTYPE *enter =
        (fmi3EnterInitializationModeTYPE *)dlsym(library, "fmi3EnterInitializationMode");
    fmi3ExitInitializationModeTYPE *leave =
        (fmi3ExitInitializationModeTYPE *)dlsym(library, "fmi3ExitInitializationMode");
    fmi3DoStepTYPE *step = (fmi3DoStepTYPE *)dlsym(library, "fmi3DoStep");
    g_terminate = (fmi3TerminateTYPE *)dlsym(library, "fmi3Terminate");
    g_free = (fmi3FreeInstanceTYPE *)dlsym(library, "fmi3FreeInstance");
    if (!instantiate || !enter || !leave || !step || !g_terminate || !g_free) {
        fprintf(stderr, "missing FMI 3.0 functions\n");
        return 2;
    }
    if (!strcmp(argv[5], "atexit"))
        atexit(at_exit); /* before the FMU registers its own: so it runs after them */
    g_instance = instantiate("exit", argv[3], argv[2], fmi3False, fmi3False, fmi3False,
                             fmi3False, NULL, 0, NULL, logger, NULL);
    double h = strtod(argv[4], NULL);
    fmi3Boolean event, terminate, early;
    fmi3Float64 reached;
    if (!g_instance ||
        enter(g_instance, fmi3False, 0.0, 0.0, fmi3False, 0.0) != fmi3OK ||
        leave(g_instance) != fmi3OK ||
        step(g_instance, 0.0, h, fmi3True, &event, &terminate, &early, &reached) != fmi3OK) {
        fprintf(stderr, "the run failed before exit\n");
        return 3;
    }
    printf("stepped to %g s; returning from main\n", h);
    fflush(stdout);
    if (!strcmp(argv[5], "free")) {
        printf("fmi3Terminate: %d\n", (int)g_terminate(g_instance));
        g_free(g_instance);
        printf("dlclose: %d\n", dlclose(library));
        fflush(stdout);
    }
    return 0;
}
