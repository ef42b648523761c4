/* A C host for the standalone FMUs: no Python anywhere in the process.
 *
 *   standalone_host SO GUID STEPS H CYCLES RESOURCES OUT [IN=VALUE]
 *
 * RESOURCES is the file: URI of the FMU's extracted resources folder, OUT the value
 * reference of a Real output, IN=VALUE a Real input held at VALUE from
 * initialization on (so that OUT moves).  First an fmi2Instantiate with an empty resource
 * location (must give NULL), then CYCLES times: fmi2Instantiate ->
 * fmi2SetupExperiment -> fmi2EnterInitializationMode -> fmi2ExitInitializationMode
 * -> fmi2SetReal(IN) -> STEPS x fmi2DoStep(H), fmi2GetReal(OUT) after the first and the last
 * -> FMU state: get, size, serialize, deserialize, set, free both
 * -> calls the FMU must refuse (NULL arrays, an unknown vr, a NaN step: fmi2Error)
 * -> fmi2Reset -> (every second cycle) initialized and stepped again, both OUT values
 * the same to the bit, fmi2Reset -> fmi2FreeInstance.  Then prints them ("value A after
 * one step, B"),
 * "libpython mapped: yes|no" from /proc/self/maps and "done", and exits 0.  Exit
 * status 2: dlopen/dlsym, 3: instantiate, 4: a call that must succeed failed, 5: a
 * call that must fail succeeded, 6: the run after a reset differed.
 */
#include <dlfcn.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

static int n_errors_logged = 0;

static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c, fmi2String m,
                   ...)
{
    va_list ap;
    (void)e;
    if (s >= fmi2Error)
        n_errors_logged++;
    if (getenv("HOST_QUIET"))
        return;
    fprintf(stderr, "[%s] %d %s: ", n ? n : "?", (int)s, c ? c : "");
    va_start(ap, m);
    vfprintf(stderr, m, ap);
    va_end(ap);
    fprintf(stderr, "\n");
}

#define SYM(name)                                                                                  \
    name##TYPE *name##_ = (name##TYPE *)dlsym(h, #name);                                           \
    if (!name##_) {                                                                                \
        printf("dlsym %s failed\n", #name);                                                        \
        return 2;                                                                                  \
    }
#define OK(call)                                                                                   \
    do {                                                                                           \
        fmi2Status st_ = (call);                                                                   \
        if (st_ > fmi2Warning) {                                                                   \
            printf("%s returned %d\n", #call, (int)st_);                                           \
            return 4;                                                                              \
        }                                                                                          \
    } while (0)
#define FAILS(call)                                                                                \
    do {                                                                                           \
        int before_ = n_errors_logged;                                                             \
        if ((call) != fmi2Error || n_errors_logged == before_) {                                   \
            printf("%s did not fail with a message\n", #call);                                     \
            return 5;                                                                              \
        }                                                                                          \
    } while (0)

int main(int argc, char **argv)
{
    if (argc != 8 && argc != 9) {
        fprintf(stderr, "usage: %s SO GUID STEPS H CYCLES RESOURCES OUT [IN=VALUE]\n", argv[0]);
        return 1;
    }
    void *h = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!h) {
        printf("dlopen failed: %s\n", dlerror());
        return 2;
    }
    SYM(fmi2Instantiate) SYM(fmi2SetupExperiment) SYM(fmi2EnterInitializationMode)
    SYM(fmi2ExitInitializationMode) SYM(fmi2GetReal) SYM(fmi2SetReal) SYM(fmi2DoStep) SYM(fmi2Terminate)
    SYM(fmi2FreeInstance) SYM(fmi2Reset) SYM(fmi2GetFMUstate) SYM(fmi2SetFMUstate)
    SYM(fmi2FreeFMUstate) SYM(fmi2SerializedFMUstateSize) SYM(fmi2SerializeFMUstate)
    SYM(fmi2DeSerializeFMUstate)
    const long steps = atol(argv[3]);
    const double step = atof(argv[4]);
    const long cycles = atol(argv[5]);
    const fmi2ValueReference out = (fmi2ValueReference)strtoul(argv[7], NULL, 10), bad = 1000000;
    char *held = argc == 9 ? strchr(argv[8], '=') : NULL;
    const fmi2ValueReference in = (fmi2ValueReference)strtoul(argc == 9 ? argv[8] : "0", NULL, 10);
    const fmi2Real in_value = held ? atof(held + 1) : 0.0;
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    double value = 0.0, first = 0.0;
    if (fmi2Instantiate_("host", fmi2CoSimulation, argv[2], "", &cb, fmi2False, fmi2False)) {
        printf("fmi2Instantiate accepted an empty resource location\n");
        return 5;
    }
    for (long k = 0; k < cycles; k++) {
        fmi2Component c = fmi2Instantiate_("host", fmi2CoSimulation, argv[2], argv[6], &cb, fmi2False,
                                           fmi2False);
        if (!c) {
            printf("fmi2Instantiate returned NULL\n");
            return 3;
        }
        OK(fmi2SetupExperiment_(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
        OK(fmi2EnterInitializationMode_(c));
        OK(fmi2ExitInitializationMode_(c));
        if (held)
            OK(fmi2SetReal_(c, &in, 1, &in_value));
        for (long i = 0; i < steps; i++) {
            OK(fmi2DoStep_(c, i * step, step, fmi2True));
            if (i == 0)
                OK(fmi2GetReal_(c, &out, 1, &first));
        }
        OK(fmi2GetReal_(c, &out, 1, &value));
        fmi2FMUstate s = NULL, s2 = NULL;
        size_t size = 0;
        OK(fmi2GetFMUstate_(c, &s));
        OK(fmi2SerializedFMUstateSize_(c, s, &size));
        fmi2Byte *bytes = malloc(size);
        OK(fmi2SerializeFMUstate_(c, s, bytes, size));
        OK(fmi2DeSerializeFMUstate_(c, bytes, size, &s2));
        OK(fmi2SetFMUstate_(c, s2));
        FAILS(fmi2DeSerializeFMUstate_(c, bytes, size - 1, &s2));
        bytes[size / 2] ^= 1;
        FAILS(fmi2DeSerializeFMUstate_(c, bytes, size, &s2));
        free(bytes);
        OK(fmi2FreeFMUstate_(c, &s));
        OK(fmi2FreeFMUstate_(c, &s2));
        FAILS(fmi2GetReal_(c, NULL, 1, NULL));
        FAILS(fmi2GetReal_(c, &bad, 1, &value));
        FAILS(fmi2DoStep_(c, steps * step, NAN, fmi2True));
        OK(fmi2Reset_(c));
        if (k % 2)
            FAILS(fmi2Terminate_(c)); /* not allowed after a reset (state: instantiated) */
        else {
            /* initialized again after the reset (a plant reuses its core): the same run */
            fmi2Real again = 0.0, first_again = 0.0;
            OK(fmi2SetupExperiment_(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
            OK(fmi2EnterInitializationMode_(c));
            OK(fmi2ExitInitializationMode_(c));
            if (held)
                OK(fmi2SetReal_(c, &in, 1, &in_value));
            for (long i = 0; i < steps; i++) {
                OK(fmi2DoStep_(c, i * step, step, fmi2True));
                if (i == 0)
                    OK(fmi2GetReal_(c, &out, 1, &first_again));
            }
            OK(fmi2GetReal_(c, &out, 1, &again));
            if (memcmp(&again, &value, sizeof value) != 0 ||
                memcmp(&first_again, &first, sizeof first) != 0) {
                fprintf(stderr, "after fmi2Reset: OUT = %.17g after one step, %.17g at the end; "
                        "first run %.17g, %.17g\n", first_again, again, first, value);
                return 6;
            }
            OK(fmi2Reset_(c));
        }
        fmi2FreeInstance_(c);
    }
    printf("value %.17g after one step, %.17g\n", first, value);
    FILE *maps = fopen("/proc/self/maps", "r");
    char line[4096];
    int python = 0;
    while (maps && fgets(line, sizeof line, maps))
        if (strstr(line, "libpython"))
            python = 1;
    if (maps)
        fclose(maps);
    printf("libpython mapped: %s\n", python ? "yes" : "no");
    printf("done\n");
    dlclose(h);
    return 0;
}
