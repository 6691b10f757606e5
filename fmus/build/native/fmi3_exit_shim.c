/*
 * The FMI 3.0 exit shim: it takes the place of pythonfmu3's binary in an FMU
 * (binaries/x86_64-linux/<modelIdentifier>.so), loads that binary from beside itself
 * (INNER_LIBRARY_NAME) and forwards every FMI 3.0 call to it, except once the process
 * is exiting or the interpreter is gone:
 *
 *   - pythonfmu3 (0.3.4) holds its interpreter state in a global shared_ptr that a C++
 *     static destructor and then the library's ELF destructor both release, the second
 *     time a freed block (the heap corrupts), and it may finalize the interpreter after
 *     the extension modules' own destructors have run (numpy's runtime then aborts the
 *     importer). The shim calls the inner library's finalizePythonInterpreter from an
 *     exit handler registered after the inner library is loaded and again after each
 *     instance's first step (so after the libraries a model loads as it runs): it runs
 *     before those destructors, and they find the pointer empty. The interpreter is
 *     finalized there if no instance holds it, else never.
 *   - once that handler has run, or a Python host has finalized its interpreter, every
 *     call is answered without entering Python (pythonfmu3 would call into a finalized
 *     interpreter, or finalize it at the wrong moment): fmi3Error, NULL for an
 *     instantiation, nothing for fmi3FreeInstance (the instance is left to the exit).
 *     An importer that frees its instances from exit handlers registered before the
 *     FMU's (OMSimulator without delete()) then exits cleanly.
 *
 * The forwarding functions are generated from pythonfmu3's fmi3FunctionTypes.h
 * (fmus/build/shim.py, FORWARD_INCLUDE): for each FMI 3.0 function F, a macro call
 * FORWARD_<kind>(F, (parameters), (arguments)).
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"

#define INNER_LIBRARY_NAME "pythonfmu3-export.so" /* must match shim.py */
#define SEEN_INSTANCES 256 /* instances whose first step re-registers the exit handler */

static void *g_inner;
static void (*g_release_state)(void);
static int (*g_py_is_initialized)(void);
static int g_exiting; /* the exit handler has run */
static int g_was_up;  /* an instance was made: the interpreter ran */
static fmi3Instance g_stepped[SEEN_INSTANCES];

static int python_gone(void)
{
    return __atomic_load_n(&g_exiting, __ATOMIC_SEQ_CST) ||
           (__atomic_load_n(&g_was_up, __ATOMIC_SEQ_CST) && g_py_is_initialized &&
            !g_py_is_initialized());
}

/* At exit (or from the FMU's own Python code, which calls it through the symbol the
 * inner library also exports): the interpreter state released once, before the
 * destructors of the libraries loaded since. */
void finalizePythonInterpreter(void)
{
    if (__atomic_exchange_n(&g_exiting, 1, __ATOMIC_SEQ_CST)) return;
    if (g_release_state && !(g_py_is_initialized && g_was_up && !g_py_is_initialized()))
        g_release_state();
}

static void register_exit_handler(void)
{
    if (g_release_state) atexit(finalizePythonInterpreter);
}

static void *inner(const char *name)
{
    if (!g_inner) {
        Dl_info info;
        char path[4096];
        if (!dladdr((void *)&inner, &info) || !info.dli_fname) return NULL;
        const char *slash = strrchr(info.dli_fname, '/');
        int length = slash ? (int)(slash - info.dli_fname) : 1;
        if (snprintf(path, sizeof path, "%.*s/%s", length, slash ? info.dli_fname : ".",
                     INNER_LIBRARY_NAME) >= (int)sizeof path)
            return NULL;
        void *handle = dlopen(path, RTLD_NOW | RTLD_LOCAL);
        if (!handle) {
            fprintf(stderr, "fmi3_exit_shim: cannot load %s: %s\n", path, dlerror());
            return NULL;
        }
        *(void **)&g_release_state = dlsym(handle, "finalizePythonInterpreter");
        *(void **)&g_py_is_initialized = dlsym(RTLD_DEFAULT, "Py_IsInitialized");
        if (!g_py_is_initialized) *(void **)&g_py_is_initialized = dlsym(handle, "Py_IsInitialized");
        g_inner = handle;
        register_exit_handler();
    }
    return dlsym(g_inner, name);
}

static void first_step(fmi3Instance instance)
{
    for (int i = 0; i < SEEN_INSTANCES; ++i) {
        fmi3Instance seen = __atomic_load_n(&g_stepped[i], __ATOMIC_SEQ_CST);
        if (seen == instance) return;
        if (!seen) {
            fmi3Instance none = NULL;
            if (__atomic_compare_exchange_n(&g_stepped[i], &none, instance, 0,
                                            __ATOMIC_SEQ_CST, __ATOMIC_SEQ_CST)) {
                register_exit_handler();
                return;
            }
            if (none == instance) return;
        }
    }
}

static void forget(fmi3Instance instance)
{
    for (int i = 0; i < SEEN_INSTANCES; ++i) {
        fmi3Instance seen = instance;
        if (__atomic_compare_exchange_n(&g_stepped[i], &seen, NULL, 0, __ATOMIC_SEQ_CST,
                                        __ATOMIC_SEQ_CST))
            return;
    }
}

#define LOOKUP(name)                                                                  \
    static name##TYPE *target;                                                        \
    if (!target) *(void **)&target = inner(#name)

#define FORWARD_STATUS(name, parameters, arguments)                                   \
    FMI3_Export fmi3Status name parameters                                            \
    {                                                                                 \
        if (python_gone()) return fmi3Error;                                          \
        LOOKUP(name);                                                                 \
        if (!target) return fmi3Error;                                                \
        return target arguments;                                                      \
    }

#define FORWARD_STEP(name, parameters, arguments)                                     \
    FMI3_Export fmi3Status name parameters                                            \
    {                                                                                 \
        if (python_gone()) return fmi3Error;                                          \
        LOOKUP(name);                                                                 \
        if (!target) return fmi3Error;                                                \
        fmi3Status status = target arguments;                                         \
        first_step(instance);                                                         \
        return status;                                                                \
    }

#define FORWARD_INSTANCE(name, parameters, arguments)                                 \
    FMI3_Export fmi3Instance name parameters                                          \
    {                                                                                 \
        if (python_gone()) return NULL;                                               \
        LOOKUP(name);                                                                 \
        if (!target) return NULL;                                                     \
        fmi3Instance made = target arguments;                                         \
        if (made) __atomic_store_n(&g_was_up, 1, __ATOMIC_SEQ_CST);                   \
        return made;                                                                  \
    }

#define FORWARD_FREE(name, parameters, arguments)                                     \
    FMI3_Export void name parameters                                                  \
    {                                                                                 \
        if (python_gone()) return; /* left to the exit: no Python call */             \
        LOOKUP(name);                                                                 \
        forget(instance);                                                             \
        if (target) target arguments;                                                 \
    }

FMI3_Export const char *fmi3GetVersion(void) { return fmi3Version; }

#include FORWARD_INCLUDE
