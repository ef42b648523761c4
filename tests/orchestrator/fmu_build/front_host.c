/* A scripted FMI 2.0 host for the front library tests: each argument after the first
 * four is one call, printed as "CALL -> STATUS" (or the value it returned).
 *
 *   front_host SO GUID RESOURCE_URI NAME CALL...
 *
 * Calls: inst | inst:nullname | inst:emptyname | inst:nullguid | inst:badguid |
 * inst:nullres | inst:res=URI | inst:nullfuncs | inst:nulllogger | inst:me |
 * setup | enter | exit | step:T:H | term | reset | free | gr:VR | sr:VR=V |
 * gr:null | ss:VR=HEX (raw bytes) | ss:VR=null | gst | sst | fst | sst:garbage |
 * sst:null | gst:null | ser (prints the size) | ser:null | ser:small |
 * des:HEX | des:null | des:0 | garbage:gr | freed:gr | rss (prints VmRSS in kB) |
 * loop:N:CALL... (the rest N times).
 *
 * The logger is the usual vfprintf one (the message is the format): a message that
 * reaches it as a format with '%' directives in it makes it read garbage varargs.
 * Exit status 0 when every call was made (whatever it returned), 2 dlopen.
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

static void* h;
static void* sym(const char* name) {
  void* p = dlsym(h, name);
  if (!p) {
    printf("dlsym %s failed\n", name);
    exit(2);
  }
  return p;
}
#define F(name) ((name##TYPE*)sym(#name))

static size_t unhex(const char* hex, char* out) {
  size_t n = 0;
  for (; hex[0] && hex[1]; hex += 2) {
    unsigned v;
    sscanf(hex, "%2x", &v);
    out[n++] = (char)v;
  }
  out[n] = '\0';
  return n;
}

static fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
static fmi2Component c = NULL, freed = NULL;
static fmi2FMUstate st = NULL;
static char* buf = NULL;
static size_t buf_size = 0;

static void call(const char* a, const char* guid, const char* uri, const char* name) {
  int s = -1;
  fmi2ValueReference vr = 0;
  if (strncmp(a, "inst", 4) == 0) {
    const char* opt = a[4] == ':' ? a + 5 : "";
    fmi2CallbackFunctions nolog = {NULL, calloc, free, NULL, NULL};
    const char* g = guid;
    const char* r = uri;
    const char* nm = name;
    fmi2Type type = fmi2CoSimulation;
    const fmi2CallbackFunctions* f = &cb;
    if (!strcmp(opt, "nullname")) nm = NULL;
    if (!strcmp(opt, "emptyname")) nm = "";
    if (!strcmp(opt, "nullguid")) g = NULL;
    if (!strcmp(opt, "badguid")) g = "{not-the-guid}";
    if (!strcmp(opt, "nullres")) r = NULL;
    if (!strncmp(opt, "res=", 4)) r = opt + 4;
    if (!strcmp(opt, "nullfuncs")) f = NULL;
    if (!strcmp(opt, "nulllogger")) f = &nolog;
    if (!strcmp(opt, "me")) type = fmi2ModelExchange;
    c = F(fmi2Instantiate)(nm, type, g, r, f, fmi2False, fmi2False);
    printf("%s -> %s\n", a, c ? "instance" : "NULL");
    return;
  }
  if (!strcmp(a, "setup")) s = F(fmi2SetupExperiment)(c, fmi2False, 0, 0, fmi2False, 0);
  else if (!strcmp(a, "enter")) s = F(fmi2EnterInitializationMode)(c);
  else if (!strcmp(a, "exit")) s = F(fmi2ExitInitializationMode)(c);
  else if (!strncmp(a, "step:", 5)) {
    double t = 0, dt = 0;
    sscanf(a + 5, "%lf:%lf", &t, &dt);
    s = F(fmi2DoStep)(c, t, dt, fmi2True);
  } else if (!strcmp(a, "term")) s = F(fmi2Terminate)(c);
  else if (!strcmp(a, "reset")) s = F(fmi2Reset)(c);
  else if (!strcmp(a, "free")) {
    F(fmi2FreeInstance)(c);
    freed = c;
    c = NULL;
    s = 0;
  } else if (!strcmp(a, "gr:null")) s = F(fmi2GetReal)(c, NULL, 1, NULL);
  else if (!strncmp(a, "gr:", 3)) {
    fmi2Real v = 0;
    vr = (fmi2ValueReference)atoi(a + 3);
    s = F(fmi2GetReal)(c, &vr, 1, &v);
    printf("%s = %.17g\n", a, v);
  } else if (!strncmp(a, "sr:", 3)) {
    fmi2Real v = atof(strchr(a, '=') + 1);
    vr = (fmi2ValueReference)atoi(a + 3);
    s = F(fmi2SetReal)(c, &vr, 1, &v);
  } else if (!strncmp(a, "ss:", 3)) {
    char text[4096];
    const char* eq = strchr(a, '=') + 1;
    fmi2String v = text;
    vr = (fmi2ValueReference)atoi(a + 3);
    if (!strcmp(eq, "null")) v = NULL;
    else unhex(eq, text);
    s = F(fmi2SetString)(c, &vr, 1, &v);
  } else if (!strcmp(a, "gst")) s = F(fmi2GetFMUstate)(c, &st);
  else if (!strcmp(a, "gst:null")) s = F(fmi2GetFMUstate)(c, NULL);
  else if (!strcmp(a, "sst")) s = F(fmi2SetFMUstate)(c, st);
  else if (!strcmp(a, "sst:null")) s = F(fmi2SetFMUstate)(c, NULL);
  else if (!strcmp(a, "sst:garbage")) {
    static char junk[256];
    memset(junk, 0x41, sizeof junk);
    s = F(fmi2SetFMUstate)(c, (fmi2FMUstate)junk);
  } else if (!strcmp(a, "fst")) s = F(fmi2FreeFMUstate)(c, &st);
  else if (!strncmp(a, "ser", 3)) {
    size_t n = 0;
    s = F(fmi2SerializedFMUstateSize)(c, st, &n);
    printf("size = %zu\n", n);
    if (s <= fmi2Warning) {
      free(buf);
      buf = (char*)malloc(n + 1);
      buf_size = n;
      if (!strcmp(a, "ser:null")) s = F(fmi2SerializeFMUstate)(c, st, NULL, n);
      else if (!strcmp(a, "ser:small")) s = F(fmi2SerializeFMUstate)(c, st, buf, n / 2);
      else s = F(fmi2SerializeFMUstate)(c, st, buf, n);
    }
  } else if (!strcmp(a, "des:null")) s = F(fmi2DeSerializeFMUstate)(c, NULL, 4, &st);
  else if (!strcmp(a, "des:0")) s = F(fmi2DeSerializeFMUstate)(c, "{}", 0, &st);
  else if (!strcmp(a, "des")) s = F(fmi2DeSerializeFMUstate)(c, buf, buf_size, &st);
  else if (!strncmp(a, "des:", 4)) {
    char bytes[4096];
    size_t n = unhex(a + 4, bytes);
    s = F(fmi2DeSerializeFMUstate)(c, bytes, n, &st);
  } else if (!strcmp(a, "garbage:gr")) {
    static char junk[4096];
    fmi2Real v;
    vr = 0;
    memset(junk, 0x5a, sizeof junk);
    s = F(fmi2GetReal)((fmi2Component)junk, &vr, 1, &v);
  } else if (!strcmp(a, "rss")) {
    char line[256];
    FILE* f = fopen("/proc/self/status", "r");
    while (f && fgets(line, sizeof line, f))
      if (!strncmp(line, "VmRSS:", 6)) printf("rss %ld\n", atol(line + 6));
    if (f) fclose(f);
    s = 0;
  } else if (!strcmp(a, "freed:gr")) {
    fmi2Real v;
    vr = 0;
    s = F(fmi2GetReal)(freed, &vr, 1, &v);
  } else {
    printf("unknown call %s\n", a);
    exit(1);
  }
  printf("%s -> %d\n", a, s);
  fflush(stdout);
}

int main(int argc, char** argv) {
  if (argc < 5) {
    fprintf(stderr, "usage: %s SO GUID RESOURCE_URI NAME CALL...\n", argv[0]);
    return 1;
  }
  h = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
  if (!h) {
    printf("dlopen failed: %s\n", dlerror());
    return 2;
  }
  for (int i = 5; i < argc; ++i) {
    if (!strncmp(argv[i], "loop:", 5)) {
      int n = atoi(argv[i] + 5);
      for (int k = 0; k < n; ++k)
        for (int j = i + 1; j < argc; ++j) call(argv[j], argv[2], argv[3], argv[4]);
      break;
    }
    call(argv[i], argv[2], argv[3], argv[4]);
  }
  printf("done\n");
  fflush(stdout);
  return 0;
}
