/*
 * fmi2_error_shim.c - FMI 2.0 Co-Simulation shim in front of pythonfmu's export library.
 *
 * pythonfmu reports every Python exception raised in a slave as fmi2Fatal, which tells
 * the importer that *all* instances of the FMU are unusable.  This shim is installed as
 * binaries/linux64/<modelIdentifier>.so; pythonfmu's library is moved beside it as
 * INNER_LIBRARY_NAME and loaded on the first fmi2Instantiate.  Every call is forwarded
 * unchanged, except that:
 *
 *   - a returned fmi2Fatal becomes fmi2Error (also for stepFinished callbacks);
 *   - log messages with status fmi2Fatal are forwarded with status fmi2Error; messages
 *     without a category get "logStatus<Status>" (fmi2Fatal: "logStatusError");
 *   - error messages always reach the importer's logger.  pythonfmu drops every log
 *     message (exceptions included) unless debug logging is on, so the inner library is
 *     always instantiated with logging on and the shim applies the importer's
 *     loggingOn/categories itself (as pythonfmu does: a flag plus an optional category
 *     list, "logAll" matching all), letting messages of status >= fmi2Error through always;
 *   - after an fmi2Fatal from the inner library (a Python exception), pythonfmu has
 *     already dropped the instance's Python objects, and calling it again (even
 *     fmi2FreeInstance) would release them twice and crash the importer later.  Such an
 *     instance only accepts calls that do not use the Python slave (fmi2FreeFMUstate,
 *     fmi2Get*Status, ...); fmi2FreeInstance frees only the shim's part, and fmi2Reset
 *     instantiates a fresh inner component;
 *   - a NULL component returns fmi2Error; a library that cannot be loaded makes
 *     fmi2Instantiate log an fmi2Error message and return NULL;
 *   - once the interpreter is finalized (the importer exiting), every call into the
 *     inner library returns fmi2Error without entering it (see python_gone);
 *     fmi2SetDebugLogging, which the shim answers itself, still returns fmi2OK.
 *
 * pythonfmu passes its (already formatted) messages as the printf-style message argument
 * without any variadic arguments, so '%' characters are escaped as "%%" before they are
 * forwarded to the importer's (printf-style) logger.
 *
 * The inner library is loaded with RTLD_LOCAL; its Py* symbols must be resolvable in the
 * importing process (a Python process, or libpython preloaded: `impactnoise fmi-env`).
 * If they are not, dlopen fails and fmi2Instantiate reports the dlerror() text instead
 * of crashing later. Unloading: see release_interpreter_state below.
 *
 * Build: cc -O2 -fPIC -shared -Wall -Wextra -Werror -pthread fmi2_error_shim.c -ldl
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define INNER_LIBRARY_NAME "pythonfmu-export.so"
#define FLAG_FILE_NAME "fmi2_error_shim_flag.txt"

/* ---- FMI 2.0 types (fmi2TypesPlatform.h / fmi2FunctionTypes.h) -------------------- */

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char *fmi2String;
typedef char fmi2Byte;

#define fmi2True 1
#define fmi2False 0

typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum {
    fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated
} fmi2StatusKind;

typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status,
                                   fmi2String, fmi2String, ...);
typedef void *(*fmi2CallbackAllocateMemory)(size_t, size_t);
typedef void (*fmi2CallbackFreeMemory)(void *);
typedef void (*fmi2StepFinished)(fmi2ComponentEnvironment, fmi2Status);

typedef struct {
    const fmi2CallbackLogger logger;
    const fmi2CallbackAllocateMemory allocateMemory;
    const fmi2CallbackFreeMemory freeMemory;
    const fmi2StepFinished stepFinished;
    const fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

/* Same layout without const members, to build the inner library's callbacks. */
typedef struct {
    fmi2CallbackLogger logger;
    fmi2CallbackAllocateMemory allocateMemory;
    fmi2CallbackFreeMemory freeMemory;
    fmi2StepFinished stepFinished;
    fmi2ComponentEnvironment componentEnvironment;
} MutableCallbacks;

#define FMI2_EXPORT __attribute__((visibility("default")))

/* ---- function table ------------------------------------------------------------------ */

/*
 * Functions taking a component first and returning fmi2Status:
 * X(name, uses_slave, parameter list (component named `c`), inner call's argument list).
 * uses_slave: the call touches pythonfmu's Python slave object, so it is refused once
 * that object is gone (see `dead` below).  The argument lists refer to `inner`, the
 * wrapped pythonfmu component.
 */
#define FMI2_FORWARDED_FUNCTIONS(X)                                                           \
    X(fmi2SetupExperiment, 1,                                                                 \
      (fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance, fmi2Real startTime, \
       fmi2Boolean stopTimeDefined, fmi2Real stopTime),                                       \
      (inner, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime))             \
    X(fmi2EnterInitializationMode, 1, (fmi2Component c), (inner))                             \
    X(fmi2ExitInitializationMode, 1, (fmi2Component c), (inner))                              \
    X(fmi2Terminate, 1, (fmi2Component c), (inner))                                           \
    X(fmi2GetReal, 1,                                                                         \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]),         \
      (inner, vr, nvr, value))                                                                \
    X(fmi2GetInteger, 1,                                                                      \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]),      \
      (inner, vr, nvr, value))                                                                \
    X(fmi2GetBoolean, 1,                                                                      \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]),      \
      (inner, vr, nvr, value))                                                                \
    X(fmi2GetString, 1,                                                                       \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]),       \
      (inner, vr, nvr, value))                                                                \
    X(fmi2SetReal, 1,                                                                         \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]),   \
      (inner, vr, nvr, value))                                                                \
    X(fmi2SetInteger, 1,                                                                      \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,                            \
       const fmi2Integer value[]),                                                            \
      (inner, vr, nvr, value))                                                                \
    X(fmi2SetBoolean, 1,                                                                      \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,                            \
       const fmi2Boolean value[]),                                                            \
      (inner, vr, nvr, value))                                                                \
    X(fmi2SetString, 1,                                                                       \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]), \
      (inner, vr, nvr, value))                                                                \
    X(fmi2GetFMUstate, 1, (fmi2Component c, fmi2FMUstate *state), (inner, state))             \
    X(fmi2SetFMUstate, 1, (fmi2Component c, fmi2FMUstate state), (inner, state))              \
    X(fmi2FreeFMUstate, 0, (fmi2Component c, fmi2FMUstate *state), (inner, state))            \
    X(fmi2SerializedFMUstateSize, 1, (fmi2Component c, fmi2FMUstate state, size_t *size),     \
      (inner, state, size))                                                                   \
    X(fmi2SerializeFMUstate, 1,                                                               \
      (fmi2Component c, fmi2FMUstate state, fmi2Byte serializedState[], size_t size),         \
      (inner, state, serializedState, size))                                                  \
    X(fmi2DeSerializeFMUstate, 1,                                                             \
      (fmi2Component c, const fmi2Byte serializedState[], size_t size, fmi2FMUstate *state),  \
      (inner, serializedState, size, state))                                                  \
    X(fmi2GetDirectionalDerivative, 0,                                                        \
      (fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,             \
       const fmi2ValueReference vKnown_ref[], size_t nKnown, const fmi2Real dvKnown[],        \
       fmi2Real dvUnknown[]),                                                                 \
      (inner, vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown, dvUnknown))                \
    X(fmi2SetRealInputDerivatives, 0,                                                         \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[], \
       const fmi2Real value[]),                                                               \
      (inner, vr, nvr, order, value))                                                         \
    X(fmi2GetRealOutputDerivatives, 0,                                                        \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[], \
       fmi2Real value[]),                                                                     \
      (inner, vr, nvr, order, value))                                                         \
    X(fmi2DoStep, 1,                                                                          \
      (fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,   \
       fmi2Boolean noSetFMUStatePriorToCurrentPoint),                                         \
      (inner, currentCommunicationPoint, communicationStepSize,                               \
       noSetFMUStatePriorToCurrentPoint))                                                     \
    X(fmi2CancelStep, 0, (fmi2Component c), (inner))                                          \
    X(fmi2GetStatus, 0, (fmi2Component c, const fmi2StatusKind s, fmi2Status *value),         \
      (inner, s, value))                                                                      \
    X(fmi2GetRealStatus, 0, (fmi2Component c, const fmi2StatusKind s, fmi2Real *value),       \
      (inner, s, value))                                                                      \
    X(fmi2GetIntegerStatus, 0, (fmi2Component c, const fmi2StatusKind s, fmi2Integer *value), \
      (inner, s, value))                                                                      \
    X(fmi2GetBooleanStatus, 0, (fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value), \
      (inner, s, value))                                                                      \
    X(fmi2GetStringStatus, 0, (fmi2Component c, const fmi2StatusKind s, fmi2String *value),   \
      (inner, s, value))

/* Functions the shim implements itself (it still resolves them in the inner library). */
typedef const char *fmi2GetTypesPlatformTYPE(void);
typedef const char *fmi2GetVersionTYPE(void);
typedef fmi2Component fmi2InstantiateTYPE(fmi2String instanceName, fmi2Type fmuType,
                                          fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                          const fmi2CallbackFunctions *functions,
                                          fmi2Boolean visible, fmi2Boolean loggingOn);
typedef void fmi2FreeInstanceTYPE(fmi2Component c);
typedef fmi2Status fmi2ResetTYPE(fmi2Component c);

#define FMI2_OWN_FUNCTIONS(X) \
    X(fmi2GetTypesPlatform)   \
    X(fmi2GetVersion)         \
    X(fmi2Instantiate)        \
    X(fmi2FreeInstance)       \
    X(fmi2Reset)

#define DECLARE_TYPE(name, uses_slave, params, args) typedef fmi2Status name##TYPE params;
FMI2_FORWARDED_FUNCTIONS(DECLARE_TYPE)
#undef DECLARE_TYPE

typedef struct {
#define OWN_MEMBER(name) name##TYPE *name;
#define FORWARDED_MEMBER(name, uses_slave, params, args) OWN_MEMBER(name)
    FMI2_OWN_FUNCTIONS(OWN_MEMBER)
    FMI2_FORWARDED_FUNCTIONS(FORWARDED_MEMBER)
#undef FORWARDED_MEMBER
#undef OWN_MEMBER
} InnerApi;

/* ---- loading the inner library ------------------------------------------------------- */

static InnerApi g_api;
static void *g_handle;
static char g_load_error[1024];
static pthread_once_t g_load_once = PTHREAD_ONCE_INIT;

__attribute__((format(printf, 1, 2))) static void load_failed(const char *format, ...)
{
    va_list args;
    va_start(args, format);
    vsnprintf(g_load_error, sizeof g_load_error, format, args);
    va_end(args);
}

/*
 * pythonfmu (0.7) keeps its interpreter state in a global shared_ptr. Its C++ destructor
 * runs among the exit handlers (registered when the library is loaded), and the ELF
 * destructor finalizePythonInterpreter, which runs after every exit handler, resets the
 * same pointer again: it releases the freed block a second time and corrupts the heap
 * (numpy's runtime then aborts the importer at exit). The shim calls
 * finalizePythonInterpreter itself from an exit handler registered after the library
 * is loaded, which runs before the C++ destructor: both then find the pointer empty.
 */
static void (*g_release_state)(void);

/*
 * Set once the interpreter the inner library runs on is finalized (by the shim's exit
 * handler or unloading). An importer may still call in afterwards, e.g. fmi2Terminate
 * from exit handlers of its own registered before ours: every call is then answered with
 * fmi2Error without entering the inner library (pythonfmu would call into the finalized
 * interpreter and crash the importer). Py_IsInitialized covers a Python host that
 * finalized its own interpreter first.
 */
static int g_finalized;
static int g_was_up; /* the interpreter ran an instance (pythonfmu starts it on instantiate) */
static int (*g_py_is_initialized)(void);

static int python_gone(void)
{
    return __atomic_load_n(&g_finalized, __ATOMIC_SEQ_CST) ||
           (__atomic_load_n(&g_was_up, __ATOMIC_SEQ_CST) && g_py_is_initialized &&
            !g_py_is_initialized());
}

static void free_live_inner(void);

static void release_interpreter_state(void) /* once, at the first of its calls */
{
    if (__atomic_exchange_n(&g_finalized, 1, __ATOMIC_SEQ_CST)) return;
    if (g_release_state) {
        if (!g_py_is_initialized || g_py_is_initialized()) /* not a Python host at its exit */
            free_live_inner(); /* the slaves go before the interpreter they live in */
        g_release_state();
    }
}

/*
 * Exit handlers run in the reverse order of their registration, C++ static destructors of
 * the libraries loaded later (Python extensions a slave imports as it runs) among them:
 * finalizing the interpreter after those destructors corrupts the heap. So the handler is
 * registered again after each instance's first step (it acts once), to run before them.
 */
static void register_exit_handler(void)
{
    if (g_release_state)
        atexit(release_interpreter_state);
}

static void load_inner(void)
{
    Dl_info info;
    if (!dladdr((void *)&load_inner, &info) || !info.dli_fname) {
        load_failed("fmi2_error_shim: cannot locate its own shared library");
        return;
    }
    const char *slash = strrchr(info.dli_fname, '/');
    int dir_len = slash ? (int)(slash - info.dli_fname) : 1;
    const char *dir = slash ? info.dli_fname : ".";
    char path[4096];
    if (snprintf(path, sizeof path, "%.*s/%s", dir_len, dir, INNER_LIBRARY_NAME)
        >= (int)sizeof path) {
        load_failed("fmi2_error_shim: path of %s too long", INNER_LIBRARY_NAME);
        return;
    }

    void *handle = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!handle) {
        load_failed("fmi2_error_shim: cannot load %s: %s", path, dlerror());
        return;
    }
    InnerApi api;
#define RESOLVE(name)                                                        \
    *(void **)&api.name = dlsym(handle, #name);                              \
    if (!api.name) {                                                         \
        load_failed("fmi2_error_shim: %s does not export %s", path, #name);  \
        dlclose(handle);                                                     \
        return;                                                              \
    }
#define RESOLVE_FORWARDED(name, uses_slave, params, args) RESOLVE(name)
    FMI2_OWN_FUNCTIONS(RESOLVE)
    FMI2_FORWARDED_FUNCTIONS(RESOLVE_FORWARDED)
#undef RESOLVE_FORWARDED
#undef RESOLVE
    const char *version = api.fmi2GetVersion();
    if (!version || strcmp(version, "2.0") != 0) {
        load_failed("fmi2_error_shim: %s implements FMI version '%s', expected '2.0'", path,
                    version ? version : "(null)");
        dlclose(handle);
        return;
    }
    g_api = api;
    g_handle = handle;
    *(void **)&g_release_state = dlsym(handle, "finalizePythonInterpreter");
    *(void **)&g_py_is_initialized = dlsym(handle, "Py_IsInitialized");
    if (!g_py_is_initialized) /* libpython in the importer's global scope, not a dependency */
        *(void **)&g_py_is_initialized = dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    register_exit_handler();
}

/* Inner components abandoned after an fmi2Fatal (see Instance.dead). */
static int g_abandoned;

/*
 * The inner library lives as long as the shim, as it would without the shim, unless an
 * abandoned component may still need its code (e.g. pythonfmu's interpreter thread).
 */
__attribute__((destructor)) static void unload_inner(void)
{
    if (g_handle && !__atomic_load_n(&g_abandoned, __ATOMIC_SEQ_CST)) {
        release_interpreter_state(); /* before the library's own destructors, as at exit */
        dlclose(g_handle);
        g_handle = NULL;
    }
}

/* ---- instances and callbacks --------------------------------------------------------- */

typedef struct {
    fmi2Component inner;
    /*
     * Set when the inner library returned fmi2Fatal.  pythonfmu (<= 0.7) then has already
     * released its references to the Python slave, class and log queue without forgetting
     * the pointers, and releases them again in fmi2FreeInstance/fmi2Reset: calling those
     * (or anything using the slave) would corrupt the importing Python process.  The
     * shim refuses such calls and never frees a dead inner component (a small leak).
     */
    int dead;
    /*
     * The slave's failure flag (see fmus/fmi_slave.py): a Boolean the slave latches
     * instead of raising, read after fmi2ExitInitializationMode and fmi2DoStep.  Its
     * value reference comes from resources/FLAG_FILE_NAME, written by fmus/shim.py.
     */
    int has_flag;
    int stepped; /* the shim's exit handler registered again after this instance's first step */
    fmi2ValueReference flag_vr;
    fmi2CallbackFunctions importer;  /* the importer's callbacks, as given */
    fmi2CallbackFunctions forwarded; /* what the inner library gets */
    char *instance_name, *guid, *resources; /* fmi2Instantiate arguments, for fmi2Reset */
    fmi2Boolean visible;
    int logging_on; /* importer's debug logging settings */
    size_t n_categories;
    char **categories;
} Instance;

/* The instances not freed yet: their inner components are freed before finalizing. */
static pthread_mutex_t g_live_lock = PTHREAD_MUTEX_INITIALIZER;
static Instance **g_live;
static size_t g_live_count, g_live_capacity;

static int track(Instance *self)
{
    pthread_mutex_lock(&g_live_lock);
    if (g_live_count == g_live_capacity) {
        size_t capacity = g_live_capacity ? 2 * g_live_capacity : 16;
        Instance **grown = realloc(g_live, capacity * sizeof *grown);
        if (!grown) {
            pthread_mutex_unlock(&g_live_lock);
            return 0;
        }
        g_live = grown;
        g_live_capacity = capacity;
    }
    g_live[g_live_count++] = self;
    pthread_mutex_unlock(&g_live_lock);
    return 1;
}

static void untrack(Instance *self)
{
    pthread_mutex_lock(&g_live_lock);
    for (size_t i = 0; i < g_live_count; ++i)
        if (g_live[i] == self) {
            g_live[i] = g_live[--g_live_count];
            break;
        }
    pthread_mutex_unlock(&g_live_lock);
}

static void free_live_inner(void)
{
    pthread_mutex_lock(&g_live_lock);
    for (size_t i = 0; i < g_live_count; ++i)
        if (!g_live[i]->dead && g_live[i]->inner) {
            g_api.fmi2FreeInstance(g_live[i]->inner);
            g_live[i]->inner = NULL;
        }
    pthread_mutex_unlock(&g_live_lock);
}

static fmi2Status demote(fmi2Status status)
{
    return status == fmi2Fatal ? fmi2Error : status;
}

static void free_categories(Instance *self)
{
    for (size_t i = 0; i < self->n_categories; ++i) free(self->categories[i]);
    free(self->categories);
    self->categories = NULL;
    self->n_categories = 0;
}

/* pythonfmu logs exceptions without a category: name them after the (demoted) status. */
static fmi2String normalized_category(fmi2Status original, fmi2String category)
{
    static const char *const by_status[] = {"logStatusOk",    "logStatusWarning",
                                            "logStatusDiscard", "logStatusError",
                                            "logStatusError", "logStatusPending"};
    int unnamed = !category || !*category;
    if (unnamed || (original == fmi2Fatal && strcmp(category, "logStatusFatal") == 0))
        return (unsigned)original <= fmi2Pending ? by_status[original] : "";
    return category;
}

static int wanted(const Instance *self, fmi2Status status, fmi2String category)
{
    if (status >= fmi2Error) return 1;
    if (!self->logging_on) return 0;
    if (self->n_categories == 0) return 1;
    for (size_t i = 0; i < self->n_categories; ++i)
        if (strcmp(self->categories[i], category) == 0 ||
            strcmp(self->categories[i], "logAll") == 0)
            return 1;
    return 0;
}

/* Forward a literal message to the importer's printf-style logger, escaping '%'. */
static void log_literal(const Instance *self, fmi2String instanceName, fmi2Status status,
                        fmi2String category, fmi2String message)
{
    if (!self->importer.logger) return;
    if (!message) message = "";
    size_t percents = 0, len = 0;
    for (; message[len]; ++len) percents += message[len] == '%';
    if (percents == 0) {
        self->importer.logger(self->importer.componentEnvironment, instanceName, status,
                              category, message);
        return;
    }
    char *escaped = malloc(len + percents + 1);
    if (!escaped) {
        self->importer.logger(self->importer.componentEnvironment, instanceName, status,
                              category, "(log message lost: out of memory)");
        return;
    }
    char *out = escaped;
    for (const char *in = message; *in; ++in) {
        *out++ = *in;
        if (*in == '%') *out++ = '%';
    }
    *out = '\0';
    self->importer.logger(self->importer.componentEnvironment, instanceName, status, category,
                          escaped);
    free(escaped);
}

/* pythonfmu's words for a Python exception, which the shim turns into fmi2Error. */
#define PYTHONFMU_FATAL "Fatal py exception encountered: "

static void shim_logger(fmi2ComponentEnvironment env, fmi2String instanceName,
                        fmi2Status status, fmi2String category, fmi2String message, ...)
{
    const Instance *self = env;
    if (!self) return;
    char *reworded = NULL;
    if (message && strncmp(message, PYTHONFMU_FATAL, strlen(PYTHONFMU_FATAL)) == 0) {
        const char *rest = message + strlen(PYTHONFMU_FATAL);
        if ((reworded = malloc(strlen(rest) + 32))) {
            sprintf(reworded, "error in the Python slave: %s", rest);
            message = reworded;
        }
    }
    category = normalized_category(status, category);
    if (wanted(self, status, category))
        log_literal(self, instanceName, demote(status), category, message);
    free(reworded);
}

static void shim_step_finished(fmi2ComponentEnvironment env, fmi2Status status)
{
    const Instance *self = env;
    if (self && self->importer.stepFinished)
        self->importer.stepFinished(self->importer.componentEnvironment, demote(status));
}

static char *duplicate(const char *s)
{
    return strdup(s ? s : "");
}

static void free_instance(Instance *self)
{
    free_categories(self);
    free(self->instance_name);
    free(self->guid);
    free(self->resources);
    free(self);
}

/* Result of an inner call: fmi2Fatal becomes fmi2Error and marks the inner component dead. */
static fmi2Status checked(Instance *self, fmi2Status status)
{
    if (status != fmi2Fatal) return status;
    if (!self->dead) __atomic_add_fetch(&g_abandoned, 1, __ATOMIC_SEQ_CST);
    self->dead = 1;
    return fmi2Error;
}

/*
 * A slave that latched its failure flag answers fmi2Error for initialisation and steps.
 * A step the slave finished (fmi2OK, fmi2Warning) has not failed: the slave's do_step
 * answers False, so fmi2Discard, whenever it fails or has failed, and the flag is read
 * only then (it costs a call into Python).
 */
static fmi2Status latched(Instance *self, const char *function, fmi2Status status)
{
    if (!self->has_flag || self->dead || status > fmi2Discard) return status;
    if (strcmp(function, "fmi2DoStep") == 0) {
        if (status != fmi2Discard) return status;
    } else if (strcmp(function, "fmi2ExitInitializationMode") != 0) {
        return status;
    }
    fmi2Boolean failed = fmi2False;
    if (checked(self, g_api.fmi2GetBoolean(self->inner, &self->flag_vr, 1, &failed)) > fmi2Warning)
        return fmi2Error;
    return failed ? fmi2Error : status;
}

/* The file path of a file: URI, percent-escapes decoded; 0 if it does not fit. */
static int uri_to_path(const char *uri, char *path, size_t size)
{
    if (strncmp(uri, "file://", 7) == 0) uri += 7;
    else if (strncmp(uri, "file:", 5) == 0) uri += 5;
    size_t n = 0;
    for (const char *in = uri; *in; ++in) {
        unsigned code;
        if (in[0] == '%' && in[1] && in[2] && sscanf(in + 1, "%2x", &code) == 1) {
            if (n + 1 >= size) return 0;
            path[n++] = (char)code;
            in += 2;
        } else {
            if (n + 1 >= size) return 0;
            path[n++] = *in;
        }
    }
    path[n] = '\0';
    return 1;
}

/* The file ``name`` relative to the resources folder, opened for reading; NULL if not. */
static FILE *open_resource(const Instance *self, const char *name)
{
    char location[4096], path[4096];
    if (!uri_to_path(self->resources, location, sizeof location)) return NULL;
    if (snprintf(path, sizeof path, "%s/%s", location, name) >= (int)sizeof path) return NULL;
    return fopen(path, "r");
}

/* Read the failure flag's value reference from the FMU's resources, if it has one. */
static void read_flag(Instance *self)
{
    FILE *file = open_resource(self, FLAG_FILE_NAME);
    if (!file) return;
    unsigned vr;
    if (fscanf(file, "%u", &vr) == 1) {
        self->flag_vr = vr;
        self->has_flag = 1;
    }
    fclose(file);
}

/*
 * Whether fmuGUID is the guid of the modelDescription.xml beside the resources folder
 * (read from the root element at the top of the file); 1 where that file is not found,
 * as the importer may keep the resources elsewhere. On a mismatch ``held`` gets the file's.
 */
static int guid_matches(const Instance *self, char *held, size_t size)
{
    char head[4096];
    FILE *file = open_resource(self, "../modelDescription.xml");
    if (!file) return 1;
    size_t n = fread(head, 1, sizeof head - 1, file);
    fclose(file);
    head[n] = '\0';
    const char *start = strstr(head, " guid=\"");
    if (!start) return 1;
    start += 7;
    const char *end = strchr(start, '"');
    if (!end) return 1;
    size_t length = (size_t)(end - start);
    if (length == strlen(self->guid) && strncmp(start, self->guid, length) == 0) return 1;
    snprintf(held, size, "%.*s", (int)length, start);
    return 0;
}

static fmi2Status refuse_dead(const Instance *self, const char *function)
{
    char message[256];
    snprintf(message, sizeof message,
             "%s: not possible after the earlier error (the Python slave is gone); "
             "call fmi2Reset or fmi2FreeInstance", function);
    log_literal(self, self->instance_name, fmi2Error, "logStatusError", message);
    return fmi2Error;
}

static fmi2Component instantiate_inner(Instance *self, fmi2Type fmuType)
{
    /* Logging always on inside: the shim filters (see header comment). */
    return g_api.fmi2Instantiate(self->instance_name, fmuType, self->guid, self->resources,
                                 &self->forwarded, self->visible, fmi2True);
}

/* ---- exported FMI 2.0 API ------------------------------------------------------------ */

FMI2_EXPORT const char *fmi2GetTypesPlatform(void)
{
    return "default";
}

FMI2_EXPORT const char *fmi2GetVersion(void)
{
    return "2.0";
}

FMI2_EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                                          fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                          const fmi2CallbackFunctions *functions,
                                          fmi2Boolean visible, fmi2Boolean loggingOn)
{
    if (!functions) return NULL;
    Instance *self = calloc(1, sizeof *self);
    if (self) {
        self->instance_name = duplicate(instanceName);
        self->guid = duplicate(fmuGUID);
        self->resources = duplicate(fmuResourceLocation);
    }
    if (!self || !self->instance_name || !self->guid || !self->resources) {
        if (self) free_instance(self);
        if (functions->logger)
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error,
                              "logStatusError", "fmi2_error_shim: out of memory");
        return NULL;
    }
    memcpy(&self->importer, functions, sizeof self->importer);
    self->visible = visible;
    self->logging_on = loggingOn != fmi2False;
    const MutableCallbacks forwarded = {
        .logger = shim_logger,
        .allocateMemory = functions->allocateMemory,
        .freeMemory = functions->freeMemory,
        .stepFinished = functions->stepFinished ? shim_step_finished : NULL,
        .componentEnvironment = self,
    };
    memcpy(&self->forwarded, &forwarded, sizeof self->forwarded);

    pthread_once(&g_load_once, load_inner);
    char held[128] = "";
    if (!g_handle) {
        log_literal(self, self->instance_name, fmi2Error, "logStatusError", g_load_error);
    } else if (!guid_matches(self, held, sizeof held)) {
        char message[512];
        snprintf(message, sizeof message,
                 "fmi2Instantiate: GUID %s is not this FMU's (%s): the importer read the "
                 "modelDescription.xml of another build of the FMU", self->guid, held);
        log_literal(self, self->instance_name, fmi2Error, "logStatusError", message);
    } else if (python_gone()) {
        log_literal(self, self->instance_name, fmi2Error, "logStatusError",
                    "fmi2Instantiate: the Python interpreter this FMU runs on has shut down "
                    "(the importing process is exiting)");
    } else if (!instanceName || !fmuResourceLocation || fmuType != fmi2CoSimulation) {
        log_literal(self, self->instance_name, fmi2Error, "logStatusError",
                    "fmi2Instantiate: instanceName and fmuResourceLocation are required and "
                    "fmuType must be fmi2CoSimulation");
    } else if ((self->inner = instantiate_inner(self, fmuType))) {
        __atomic_store_n(&g_was_up, 1, __ATOMIC_SEQ_CST);
        read_flag(self);
        if (track(self)) return self;
        g_api.fmi2FreeInstance(self->inner);
        log_literal(self, self->instance_name, fmi2Error, "logStatusError",
                    "fmi2_error_shim: out of memory");
    }
    free_instance(self);
    return NULL;
}

FMI2_EXPORT void fmi2FreeInstance(fmi2Component c)
{
    Instance *self = c;
    if (!self) return;
    untrack(self);
    if (!self->dead && !python_gone()) g_api.fmi2FreeInstance(self->inner);
    free_instance(self);
}

FMI2_EXPORT fmi2Status fmi2Reset(fmi2Component c)
{
    Instance *self = c;
    if (!self || python_gone()) return fmi2Error;
    if (!self->dead) return checked(self, g_api.fmi2Reset(self->inner));
    /* The dead component is abandoned (see Instance.dead); start over with a new one. */
    fmi2Component fresh = instantiate_inner(self, fmi2CoSimulation);
    if (!fresh) return fmi2Error;
    self->inner = fresh;
    self->dead = 0;
    return fmi2OK;
}

FMI2_EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn,
                                           size_t nCategories, const fmi2String categories[])
{
    Instance *self = c;
    if (!self) return fmi2Error;
    if (nCategories > 0 && !categories) {
        log_literal(self, self->instance_name, fmi2Error, "logStatusError",
                    "fmi2SetDebugLogging: categories is NULL but nCategories > 0");
        return fmi2Error;
    }
    char **copy = nCategories ? calloc(nCategories, sizeof *copy) : NULL;
    int failed = nCategories && !copy;
    for (size_t i = 0; copy && i < nCategories; ++i)
        failed |= !(copy[i] = duplicate(categories[i]));
    if (failed) {
        for (size_t i = 0; copy && i < nCategories; ++i) free(copy[i]);
        free(copy);
        log_literal(self, self->instance_name, fmi2Error, "logStatusError",
                    "fmi2SetDebugLogging: out of memory");
        return fmi2Error;
    }
    free_categories(self);
    self->logging_on = loggingOn != fmi2False;
    self->categories = copy;
    self->n_categories = nCategories;
    return fmi2OK;
}

#define DEFINE_FORWARDER(name, uses_slave, params, args)                     \
    FMI2_EXPORT fmi2Status name params                                       \
    {                                                                        \
        Instance *self = c;                                                  \
        if (!self || python_gone()) return fmi2Error;                        \
        if ((uses_slave) && self->dead) return refuse_dead(self, #name);     \
        fmi2Component inner = self->inner;                                   \
        fmi2Status status = latched(self, #name, checked(self, g_api.name args)); \
        if (!self->stepped && strcmp(#name, "fmi2DoStep") == 0) {            \
            self->stepped = 1;                                               \
            register_exit_handler();                                         \
        }                                                                    \
        return status;                                                       \
    }
FMI2_FORWARDED_FUNCTIONS(DEFINE_FORWARDER)
#undef DEFINE_FORWARDER
