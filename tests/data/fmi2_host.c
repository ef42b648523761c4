/* A minimal FMI 2.0 co-simulation host: the standard call sequence, nothing else.
 *
 *   fmi2_host SO GUID RESOURCE_URI STEPS H [VR=VALUE ...] [-- VR ...]
 *
 * dlopen -> fmi2Instantiate -> fmi2SetupExperiment -> fmi2EnterInitializationMode
 * -> fmi2SetReal(VR=VALUE ...) -> fmi2ExitInitializationMode -> STEPS x fmi2DoStep(H)
 * -> fmi2GetReal(VR ...) printed as "out VR VALUE" -> fmi2Terminate -> fmi2FreeInstance
 * -> dlclose -> exit(0).  Exit status: 0 done, 2 dlopen/dlsym, 3 instantiate, 4 a call
 * returned an error (printed as "NAME returned STATUS").  loggingOn is fmi2True unless
 * FMI2_HOST_LOGGING=0.  Compiled by the tests against the FMI 2.0 headers fmpy ships.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c,
                   fmi2String m, ...) {
  va_list ap;
  (void)e;
  fprintf(stderr, "[%s] %d %s: ", n ? n : "?", (int)s, c ? c : "");
  va_start(ap, m);
  vfprintf(stderr, m, ap);
  va_end(ap);
  fprintf(stderr, "\n");
}

#define SYM(name)                                                     \
  name##TYPE* name##_ = (name##TYPE*)dlsym(h, #name);                 \
  if (!name##_) {                                                     \
    printf("dlsym %s failed: %s\n", #name, dlerror());                \
    return 2;                                                         \
  }
#define CHECK(call)                                                   \
  do {                                                                \
    fmi2Status st_ = (call);                                          \
    if (st_ > fmi2Warning) {                                          \
      printf("%s returned %d\n", #call, (int)st_);                    \
      fflush(stdout);                                                 \
      return 4;                                                       \
    }                                                                 \
  } while (0)

int main(int argc, char** argv) {
  if (argc < 6) {
    fprintf(stderr, "usage: %s SO GUID RESOURCE_URI STEPS H [VR=VALUE ...] [-- VR ...]\n",
            argv[0]);
    return 1;
  }
  void* h = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
  if (!h) {
    printf("dlopen failed: %s\n", dlerror());
    return 2;
  }
  SYM(fmi2Instantiate) SYM(fmi2SetupExperiment) SYM(fmi2EnterInitializationMode)
  SYM(fmi2ExitInitializationMode) SYM(fmi2SetReal) SYM(fmi2GetReal) SYM(fmi2DoStep)
  SYM(fmi2Terminate) SYM(fmi2FreeInstance)
  long steps = atol(argv[4]);
  double step = atof(argv[5]);
  fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
  const char* logging = getenv("FMI2_HOST_LOGGING");
  fmi2Boolean logging_on = (logging && strcmp(logging, "0") == 0) ? fmi2False : fmi2True;
  fmi2Component c = fmi2Instantiate_("host", fmi2CoSimulation, argv[2], argv[3], &cb,
                                     fmi2False, logging_on);
  if (!c) {
    printf("instantiate failed\n");
    fflush(stdout);
    return 3;
  }
  CHECK(fmi2SetupExperiment_(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
  CHECK(fmi2EnterInitializationMode_(c));
  int i = 6;
  for (; i < argc && strcmp(argv[i], "--") != 0; ++i) {
    fmi2ValueReference vr = (fmi2ValueReference)strtoul(argv[i], NULL, 10);
    const char* eq = strchr(argv[i], '=');
    fmi2Real v = eq ? atof(eq + 1) : 0.0;
    CHECK(fmi2SetReal_(c, &vr, 1, &v));
  }
  CHECK(fmi2ExitInitializationMode_(c));
  for (long k = 0; k < steps; ++k) CHECK(fmi2DoStep_(c, k * step, step, fmi2True));
  for (++i; i < argc; ++i) {
    fmi2ValueReference vr = (fmi2ValueReference)strtoul(argv[i], NULL, 10);
    fmi2Real v;
    CHECK(fmi2GetReal_(c, &vr, 1, &v));
    printf("out %u %.17g\n", (unsigned)vr, v);
  }
  fflush(stdout);
  CHECK(fmi2Terminate_(c));
  fmi2FreeInstance_(c);
  if (dlclose(h) != 0) {
    printf("dlclose failed: %s\n", dlerror());
    return 2;
  }
  return 0;
}
