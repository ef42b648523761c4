/* vargain's FMI 2.0 front library for pythonfmu FMUs (Linux).
 *
 * pythonfmu 0.7's export library (libpythonfmu-export.so) corrupts the heap when it
 * is torn down: PySlaveInstance.cpp holds the interpreter state in a namespace-scope
 * `std::shared_ptr<PyState> pyState` *and* resets it from an ELF destructor
 * (`__attribute__((destructor)) onLibraryUnload` -> `finalizePythonInterpreter`).
 * At exit() the shared_ptr's static destructor (registered with __cxa_atexit) runs
 * first and frees the 128-byte control block; then _dl_fini runs onLibraryUnload,
 * which assigns nullptr to the destroyed shared_ptr and decrements the use count
 * inside the freed block.  glibc notices later, in some other free() ("corrupted
 * unsorted chunks", "corrupted double-linked list"), depending on the heap layout.
 *
 * This library is what the FMU's binaries/linux64/<modelIdentifier>.so is; the stock
 * pythonfmu library sits beside it as libpythonfmu-export.so, unchanged.  It
 *
 *  1. loads the stock library by absolute path (RTLD_LOCAL | RTLD_NODELETE: a private
 *     copy per FMU file, never unloaded, as glibc already pins the first copy because
 *     of its STB_GNU_UNIQUE symbols);
 *  2. right after that load, registers an atexit handler that calls the stock
 *     library's own `finalizePythonInterpreter()`.  atexit handlers run last-in
 *     first-out, so it runs *before* the shared_ptr's static destructor, which was
 *     registered while the stock library was loaded: the shared_ptr is reset while it
 *     is alive (C hosts: the interpreter pythonfmu started is finalized there, from
 *     the thread that started it), and the two later teardown steps find it empty;
 *  3. forwards every fmi2 function to the stock library, with two corrections of
 *     what the host sees:
 *     - logging: pythonfmu forwards log messages only while the host has debug
 *       logging on, so with a master's defaults (fmpy: off) an error message
 *       never reaches it.  The front library keeps pythonfmu's logging always on
 *       and filters itself: messages with status fmi2Warning or worse always
 *       reach the host's logger; the others only while the host asked for debug
 *       logging (and, if it named categories, only those categories);
 *     - status: pythonfmu can only report a Python exception as fmi2Fatal.  The
 *       vargain adapter raises only to fail a call on purpose (invalid
 *       parameters in fmi2ExitInitializationMode, a step it cannot honour in
 *       fmi2DoStep) and keeps the instance safe to use and free afterwards, so
 *       for those two calls fmi2Fatal is reported as what it is, fmi2Error.
 *
 * The library itself is linked with -z nodelete, so dlclose() never runs the handler
 * early (in a C host that would finalize the interpreter under other live FMUs).
 * If the stock library cannot be loaded (typically: a C host that did not preload
 * libpython), fmi2Instantiate reports why through the host's logger and returns NULL.
 *
 * Built by `vargain build` with the C compiler against the FMI 2.0 headers that fmpy
 * ships; see docs/fmus.md ("Native teardown").
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifndef VARGAIN_STOCK_LIBRARY
#define VARGAIN_STOCK_LIBRARY "libpythonfmu-export.so"
#endif

static void* stock = NULL;
static char load_error[8192] = "";

#define VARGAIN_FMI2_FUNCTIONS(X)                                                     \
  X(fmi2GetTypesPlatform) X(fmi2GetVersion) X(fmi2SetDebugLogging) X(fmi2Instantiate) \
  X(fmi2FreeInstance) X(fmi2SetupExperiment) X(fmi2EnterInitializationMode)           \
  X(fmi2ExitInitializationMode) X(fmi2Terminate) X(fmi2Reset) X(fmi2GetReal)           \
  X(fmi2GetInteger) X(fmi2GetBoolean) X(fmi2GetString) X(fmi2SetReal)                  \
  X(fmi2SetInteger) X(fmi2SetBoolean) X(fmi2SetString) X(fmi2GetFMUstate)              \
  X(fmi2SetFMUstate) X(fmi2FreeFMUstate) X(fmi2SerializedFMUstateSize)                 \
  X(fmi2SerializeFMUstate) X(fmi2DeSerializeFMUstate) X(fmi2GetDirectionalDerivative) \
  X(fmi2SetRealInputDerivatives) X(fmi2GetRealOutputDerivatives) X(fmi2DoStep)         \
  X(fmi2CancelStep) X(fmi2GetStatus) X(fmi2GetRealStatus) X(fmi2GetIntegerStatus)      \
  X(fmi2GetBooleanStatus) X(fmi2GetStringStatus)

#define VARGAIN_POINTER(name) static name##TYPE* p_##name = NULL;
VARGAIN_FMI2_FUNCTIONS(VARGAIN_POINTER)

static void (*stock_finalize)(void) = NULL;

static void finalize_before_static_destructors(void) {
  if (stock_finalize) stock_finalize();
}

__attribute__((constructor)) static void load_stock_library(void) {
  Dl_info self;
  if (!dladdr((void*)&load_stock_library, &self) || !self.dli_fname) {
    snprintf(load_error, sizeof load_error, "cannot locate the FMU's own binary (dladdr)");
    return;
  }
  char path[4096];
  const char* slash = strrchr(self.dli_fname, '/');
  size_t dir = slash ? (size_t)(slash - self.dli_fname) + 1 : 0;
  if (dir + sizeof VARGAIN_STOCK_LIBRARY > sizeof path) {
    snprintf(load_error, sizeof load_error, "path too long: %s", self.dli_fname);
    return;
  }
  memcpy(path, self.dli_fname, dir);
  memcpy(path + dir, VARGAIN_STOCK_LIBRARY, sizeof VARGAIN_STOCK_LIBRARY);
  stock = dlopen(path, RTLD_NOW | RTLD_LOCAL | RTLD_NODELETE);
  if (!stock) {
    const char* why = dlerror();
    snprintf(load_error, sizeof load_error,
             "cannot load the pythonfmu library %s: %s%s", path, why ? why : "?",
             (why && strstr(why, "undefined symbol") && strstr(why, "Py"))
                 ? " (a C host must load libpython first, e.g. "
                   "LD_PRELOAD=/path/to/libpython3.X.so; see the FMU's documentation)"
                 : "");
    return;
  }
#define VARGAIN_RESOLVE(name) p_##name = (name##TYPE*)dlsym(stock, #name);
  VARGAIN_FMI2_FUNCTIONS(VARGAIN_RESOLVE)
  stock_finalize = (void (*)(void))dlsym(stock, "finalizePythonInterpreter");
  /* After the stock library's static initializers: runs before its static destructors. */
  if (stock_finalize) atexit(finalize_before_static_destructors);
}

/* ---------------------------------------------------------------- logging */
/* One per instance: the host's callbacks, and those the stock library gets. */
typedef struct front_instance {
  fmi2CallbackFunctions host;
  fmi2CallbackFunctions stock;
  fmi2Boolean host_logging;
  size_t n_categories;
  char** categories;
  fmi2Component component;
  struct front_instance* next;
} front_instance;

static pthread_mutex_t instances_lock = PTHREAD_MUTEX_INITIALIZER;

/* Set while fmi2ExitInitializationMode / fmi2DoStep run on this thread. */
static __thread int in_failable_call = 0;
static front_instance* instances = NULL;

static front_instance* find_instance(fmi2Component c) {
  pthread_mutex_lock(&instances_lock);
  front_instance* it = instances;
  while (it && it->component != c) it = it->next;
  pthread_mutex_unlock(&instances_lock);
  return it;
}

static void clear_categories(front_instance* inst) {
  for (size_t i = 0; i < inst->n_categories; ++i) free(inst->categories[i]);
  free(inst->categories);
  inst->categories = NULL;
  inst->n_categories = 0;
}

static int wanted(const front_instance* inst, fmi2Status status, fmi2String category) {
  if (status >= fmi2Warning) return 1;
  if (!inst->host_logging) return 0;
  if (inst->n_categories == 0) return 1;
  for (size_t i = 0; i < inst->n_categories; ++i)
    if (category && strcmp(inst->categories[i], category) == 0) return 1;
  return 0;
}

/* pythonfmu passes each message as the format string, with no arguments: it is
 * forwarded as it is (a Python host's ctypes logger cannot read varargs anyway). */
static void front_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                         fmi2String category, fmi2String message, ...) {
  front_instance* inst = (front_instance*)env;
  if (!inst || !inst->host.logger) return;
  if (status == fmi2Fatal && in_failable_call) {
    /* pythonfmu's report of the exception with which the adapter failed the call on
     * purpose, after logging the reason itself: an fmi2Error trace, debug logging only. */
    status = fmi2Error;
    if (!inst->host_logging) return;
  }
  if (!wanted(inst, status, category)) return;
  inst->host.logger(inst->host.componentEnvironment, name, status, category, message);
}

/* ---------------------------------------------------------------- forwarding */
const char* fmi2GetTypesPlatform(void) {
  return p_fmi2GetTypesPlatform ? p_fmi2GetTypesPlatform() : fmi2TypesPlatform;
}
const char* fmi2GetVersion(void) {
  return p_fmi2GetVersion ? p_fmi2GetVersion() : fmi2Version;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions* functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
  if (!p_fmi2Instantiate) {
    if (functions && functions->logger)
      functions->logger(functions->componentEnvironment, instanceName, fmi2Error,
                        "logStatusError", "%s",
                        load_error[0] ? load_error : "fmi2Instantiate not found");
    return NULL;
  }
  if (!functions)
    return p_fmi2Instantiate(instanceName, fmuType, guid, resources, functions, visible,
                             loggingOn);
  front_instance* inst = (front_instance*)calloc(1, sizeof *inst);
  if (!inst) return NULL;
  inst->host = *functions;
  inst->stock = *functions;
  inst->stock.logger = front_logger;
  inst->stock.componentEnvironment = inst;
  inst->host_logging = loggingOn;
  fmi2Component c = p_fmi2Instantiate(instanceName, fmuType, guid, resources, &inst->stock,
                                      visible, fmi2True);
  if (!c) {
    free(inst);
    return NULL;
  }
  inst->component = c;
  pthread_mutex_lock(&instances_lock);
  inst->next = instances;
  instances = inst;
  pthread_mutex_unlock(&instances_lock);
  return c;
}

void fmi2FreeInstance(fmi2Component c) {
  if (p_fmi2FreeInstance) p_fmi2FreeInstance(c); /* may still log through inst */
  pthread_mutex_lock(&instances_lock);
  front_instance** at = &instances;
  while (*at && (*at)->component != c) at = &(*at)->next;
  front_instance* inst = *at;
  if (inst) *at = inst->next;
  pthread_mutex_unlock(&instances_lock);
  if (inst) {
    clear_categories(inst);
    free(inst);
  }
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                               const fmi2String categories[]) {
  if (!p_fmi2SetDebugLogging) return fmi2Error;
  front_instance* inst = find_instance(c);
  if (!inst) return p_fmi2SetDebugLogging(c, on, n, categories);
  clear_categories(inst);
  inst->host_logging = on;
  if (on && n > 0 && categories) {
    inst->categories = (char**)calloc(n, sizeof(char*));
    if (!inst->categories) return fmi2Error;
    for (size_t i = 0; i < n; ++i) inst->categories[i] = strdup(categories[i] ? categories[i] : "");
    inst->n_categories = n;
  }
  /* pythonfmu keeps forwarding everything; front_logger filters. */
  return p_fmi2SetDebugLogging(c, fmi2True, 0, NULL);
}

/* The two calls the vargain adapter fails on purpose: fmi2Fatal means fmi2Error. */
fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
  if (!p_fmi2ExitInitializationMode) return fmi2Error;
  in_failable_call = 1;
  fmi2Status s = p_fmi2ExitInitializationMode(c);
  in_failable_call = 0;
  return s == fmi2Fatal ? fmi2Error : s;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
  if (!p_fmi2DoStep) return fmi2Error;
  in_failable_call = 1;
  fmi2Status s = p_fmi2DoStep(c, t, h, noSetPrior);
  in_failable_call = 0;
  return s == fmi2Fatal ? fmi2Error : s;
}

/* Every other function returns fmi2Status; a missing one (never: the instance could
 * not exist without the library) is an fmi2Error. */
#define VARGAIN_STATUS_FORWARD(name, params, args) \
  fmi2Status name params { return p_##name ? p_##name args : fmi2Error; }

VARGAIN_STATUS_FORWARD(fmi2SetupExperiment,
                       (fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real start,
                        fmi2Boolean stopDef, fmi2Real stop),
                       (c, tolDef, tol, start, stopDef, stop))
VARGAIN_STATUS_FORWARD(fmi2EnterInitializationMode, (fmi2Component c), (c))
VARGAIN_STATUS_FORWARD(fmi2Terminate, (fmi2Component c), (c))
VARGAIN_STATUS_FORWARD(fmi2Reset, (fmi2Component c), (c))
VARGAIN_STATUS_FORWARD(fmi2GetReal,
                       (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                        fmi2Real v[]),
                       (c, vr, n, v))
VARGAIN_STATUS_FORWARD(fmi2GetInteger,
                       (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                        fmi2Integer v[]),
                       (c, vr, n, v))
VARGAIN_STATUS_FORWARD(fmi2GetBoolean,
                       (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                        fmi2Boolean v[]),
                       (c, vr, n, v))
VARGAIN_STATUS_FORWARD(fmi2GetString,
                       (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                        fmi2String v[]),
                       (c, vr, n, v))
VARGAIN_STATUS_FORWARD(fmi2SetReal,
                       (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                        const fmi2Real v[]),
                       (c, vr, n, v))
VARGAIN_STATUS_FORWARD(fmi2SetInteger,
                       (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                        const fmi2Integer v[]),
                       (c, vr, n, v))
VARGAIN_STATUS_FORWARD(fmi2SetBoolean,
                       (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                        const fmi2Boolean v[]),
                       (c, vr, n, v))
VARGAIN_STATUS_FORWARD(fmi2SetString,
                       (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                        const fmi2String v[]),
                       (c, vr, n, v))
VARGAIN_STATUS_FORWARD(fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate* s), (c, s))
VARGAIN_STATUS_FORWARD(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), (c, s))
VARGAIN_STATUS_FORWARD(fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate* s), (c, s))
VARGAIN_STATUS_FORWARD(fmi2SerializedFMUstateSize,
                       (fmi2Component c, fmi2FMUstate s, size_t* size), (c, s, size))
VARGAIN_STATUS_FORWARD(fmi2SerializeFMUstate,
                       (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size),
                       (c, s, b, size))
VARGAIN_STATUS_FORWARD(fmi2DeSerializeFMUstate,
                       (fmi2Component c, const fmi2Byte b[], size_t size, fmi2FMUstate* s),
                       (c, b, size, s))
VARGAIN_STATUS_FORWARD(fmi2GetDirectionalDerivative,
                       (fmi2Component c, const fmi2ValueReference u[], size_t nu,
                        const fmi2ValueReference z[], size_t nz, const fmi2Real dz[],
                        fmi2Real du[]),
                       (c, u, nu, z, nz, dz, du))
VARGAIN_STATUS_FORWARD(fmi2SetRealInputDerivatives,
                       (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                        const fmi2Integer order[], const fmi2Real v[]),
                       (c, vr, n, order, v))
VARGAIN_STATUS_FORWARD(fmi2GetRealOutputDerivatives,
                       (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                        const fmi2Integer order[], fmi2Real v[]),
                       (c, vr, n, order, v))
VARGAIN_STATUS_FORWARD(fmi2CancelStep, (fmi2Component c), (c))
VARGAIN_STATUS_FORWARD(fmi2GetStatus,
                       (fmi2Component c, const fmi2StatusKind k, fmi2Status* v), (c, k, v))
VARGAIN_STATUS_FORWARD(fmi2GetRealStatus,
                       (fmi2Component c, const fmi2StatusKind k, fmi2Real* v), (c, k, v))
VARGAIN_STATUS_FORWARD(fmi2GetIntegerStatus,
                       (fmi2Component c, const fmi2StatusKind k, fmi2Integer* v), (c, k, v))
VARGAIN_STATUS_FORWARD(fmi2GetBooleanStatus,
                       (fmi2Component c, const fmi2StatusKind k, fmi2Boolean* v), (c, k, v))
VARGAIN_STATUS_FORWARD(fmi2GetStringStatus,
                       (fmi2Component c, const fmi2StatusKind k, fmi2String* v), (c, k, v))
