/* An FMI 2.0 co-simulation host that executes a script of FMI calls (the hostile-host tests).
 *
 *   fmi2_script_host SCRIPT        (SCRIPT = "-" reads standard input)
 *
 * One command per line, tokens separated by blanks, '#' starts a comment.  L is a library slot,
 * I an instance slot, S a state slot, B a byte-buffer slot (0..15 each).  A string argument is
 * NULL (the null pointer) or x:HEX (its bytes, hex encoded; "x:" is the empty string).
 *
 *   load L PATH                         dlopen(PATH, RTLD_NOW | RTLD_LOCAL), resolve fmi2*
 *   dlclose L
 *   inst I L NAME GUID URI VISIBLE LOGGING   fmi2Instantiate(NAME, fmi2CoSimulation, ...)
 *   debug I ON                          fmi2SetDebugLogging(c, ON, 0, NULL)
 *   setup I START                       fmi2SetupExperiment(c, false, 0, START, false, 0)
 *   enter I | exit I | term I | reset I | free I
 *   setr I VR VALUE ...  seti I VR VALUE ...  setb I VR VALUE ...  sets I VR STRING ...
 *   getr I VR ...        geti I VR ...        getb I VR ...        gets I VR ...
 *   step I T H                          fmi2DoStep(c, T, H, fmi2True)
 *   run I N T0 H VR ...                 N x (fmi2DoStep(c, T0 + k H, H); fmi2GetReal(VR ...)),
 *                                       stopping at the first status > fmi2Warning
 *   getstate I S | setstate I S | freestate I S
 *   ser I S B                           fmi2SerializedFMUstateSize + fmi2SerializeFMUstate into B
 *   deser I B S                         fmi2DeSerializeFMUstate(B) into S
 *   buf B HEX                           B := bytes
 *   half B | flip B OFFSET              B := its first half | B with byte OFFSET % size inverted
 *   echo WORD
 *
 * Output, flushed line by line (so that what ran before a crash is kept):
 *   "> CMD ..."       before each call;
 *   "log NAME STATUS CATEGORY: TEXT"   for each message the FMU logs: the logger is the
 *                     standard one a C host writes, vfprintf(stdout, message, args);
 *   "= VR VALUE"      each value read (reals with %.17g, strings hex encoded, "= null" for NULL);
 *   "< CMD status=N"  after each call that returns a status; "< inst I ptr=0|1", "< load L ok".
 * "< CMD I skipped no-instance" for a command on a slot without an instance (fmi2Instantiate
 * returned NULL).  "end" is printed after the last command; the exit status is 0 then, 1 for a script error.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

#define SLOTS 16
#define MAXTOK 4096

typedef struct {
  void* h;
  fmi2InstantiateTYPE* instantiate;
  fmi2SetDebugLoggingTYPE* debug;
  fmi2SetupExperimentTYPE* setup;
  fmi2EnterInitializationModeTYPE* enter;
  fmi2ExitInitializationModeTYPE* exit_init;
  fmi2TerminateTYPE* terminate;
  fmi2ResetTYPE* reset;
  fmi2FreeInstanceTYPE* free_instance;
  fmi2SetRealTYPE* set_real;
  fmi2GetRealTYPE* get_real;
  fmi2SetIntegerTYPE* set_integer;
  fmi2GetIntegerTYPE* get_integer;
  fmi2SetBooleanTYPE* set_boolean;
  fmi2GetBooleanTYPE* get_boolean;
  fmi2SetStringTYPE* set_string;
  fmi2GetStringTYPE* get_string;
  fmi2DoStepTYPE* do_step;
  fmi2GetFMUstateTYPE* get_state;
  fmi2SetFMUstateTYPE* set_state;
  fmi2FreeFMUstateTYPE* free_state;
  fmi2SerializedFMUstateSizeTYPE* state_size;
  fmi2SerializeFMUstateTYPE* serialize;
  fmi2DeSerializeFMUstateTYPE* deserialize;
} Lib;

typedef struct {
  fmi2Component c;
  Lib* lib;
} Inst;

static Lib libs[SLOTS];
static Inst insts[SLOTS];
static fmi2FMUstate states[SLOTS];
static struct {
  unsigned char* data;
  size_t size;
} bufs[SLOTS];

/* The logger every C host example writes: the message is the format. */
static void host_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                        fmi2String category, fmi2String message, ...) {
  va_list ap;
  (void)env;
  printf("log %s %d %s: ", name ? name : "(null)", (int)status, category ? category : "(null)");
  if (message) {
    va_start(ap, message);
    vfprintf(stdout, message, ap);
    va_end(ap);
  } else {
    printf("<NULL message>");
  }
  printf("\n");
  fflush(stdout);
}

static int hexval(int ch) {
  if (ch >= '0' && ch <= '9') return ch - '0';
  if (ch >= 'a' && ch <= 'f') return ch - 'a' + 10;
  if (ch >= 'A' && ch <= 'F') return ch - 'A' + 10;
  return -1;
}

/* Decode HEX into a new NUL-terminated buffer; *n gets the byte count.  NULL on bad hex. */
static unsigned char* unhex(const char* s, size_t* n) {
  size_t len = strlen(s);
  if (len % 2) return NULL;
  unsigned char* out = malloc(len / 2 + 1);
  for (size_t i = 0; i < len / 2; ++i) {
    int a = hexval(s[2 * i]), b = hexval(s[2 * i + 1]);
    if (a < 0 || b < 0) {
      free(out);
      return NULL;
    }
    out[i] = (unsigned char)(a * 16 + b);
  }
  out[len / 2] = 0;
  if (n) *n = len / 2;
  return out;
}

static void print_hex(const unsigned char* p, size_t n) {
  for (size_t i = 0; i < n; ++i) printf("%02x", p[i]);
}

/* A string argument: NULL or x:HEX.  *ok = 0 on a malformed token. */
static char* str_arg(const char* tok, int* ok) {
  *ok = 1;
  if (strcmp(tok, "NULL") == 0) return NULL;
  if (strncmp(tok, "x:", 2) != 0) {
    *ok = 0;
    return NULL;
  }
  char* s = (char*)unhex(tok + 2, NULL);
  if (!s) *ok = 0;
  return s;
}

static int slot(const char* tok) {
  char* end;
  long v = strtol(tok, &end, 10);
  return (*end || v < 0 || v >= SLOTS) ? -1 : (int)v;
}

static int fail(int line, const char* why) {
  printf("script error at line %d: %s\n", line, why);
  fflush(stdout);
  return 1;
}

#define RESOLVE(field, name)                                       \
  do {                                                             \
    L->field = (name##TYPE*)dlsym(L->h, #name);                    \
    if (!L->field) {                                               \
      printf("< load %d missing %s\n", l, #name);                  \
      fflush(stdout);                                              \
      return 0;                                                    \
    }                                                              \
  } while (0)

static int load(int l, const char* path) {
  Lib* L = &libs[l];
  L->h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
  if (!L->h) {
    printf("< load %d failed %s\n", l, dlerror());
    fflush(stdout);
    return 0;
  }
  RESOLVE(instantiate, fmi2Instantiate);
  RESOLVE(debug, fmi2SetDebugLogging);
  RESOLVE(setup, fmi2SetupExperiment);
  RESOLVE(enter, fmi2EnterInitializationMode);
  RESOLVE(exit_init, fmi2ExitInitializationMode);
  RESOLVE(terminate, fmi2Terminate);
  RESOLVE(reset, fmi2Reset);
  RESOLVE(free_instance, fmi2FreeInstance);
  RESOLVE(set_real, fmi2SetReal);
  RESOLVE(get_real, fmi2GetReal);
  RESOLVE(set_integer, fmi2SetInteger);
  RESOLVE(get_integer, fmi2GetInteger);
  RESOLVE(set_boolean, fmi2SetBoolean);
  RESOLVE(get_boolean, fmi2GetBoolean);
  RESOLVE(set_string, fmi2SetString);
  RESOLVE(get_string, fmi2GetString);
  RESOLVE(do_step, fmi2DoStep);
  RESOLVE(get_state, fmi2GetFMUstate);
  RESOLVE(set_state, fmi2SetFMUstate);
  RESOLVE(free_state, fmi2FreeFMUstate);
  RESOLVE(state_size, fmi2SerializedFMUstateSize);
  RESOLVE(serialize, fmi2SerializeFMUstate);
  RESOLVE(deserialize, fmi2DeSerializeFMUstate);
  printf("< load %d ok\n", l);
  fflush(stdout);
  return 1;
}

static void done(const char* cmd, int i, fmi2Status st) {
  printf("< %s %d status=%d\n", cmd, i, (int)st);
  fflush(stdout);
}

static fmi2CallbackFunctions callbacks = {host_logger, calloc, free, NULL, NULL};

/* get/set of N value references of one type: tok[2..] */
static int values(int line, const char* cmd, Inst* in, int i, char** tok, int ntok) {
  int set = cmd[0] == 's';
  char type = cmd[3];
  size_t n = set ? (size_t)(ntok - 2) / 2 : (size_t)(ntok - 2);
  if (set && (ntok - 2) % 2) return fail(line, "set needs VR VALUE pairs");
  fmi2ValueReference* vr = calloc(n + 1, sizeof *vr);
  fmi2Real* r = calloc(n + 1, sizeof *r);
  fmi2Integer* k = calloc(n + 1, sizeof *k);
  fmi2Boolean* b = calloc(n + 1, sizeof *b);
  fmi2String* s = calloc(n + 1, sizeof *s);
  int ok = 1;
  for (size_t j = 0; j < n; ++j) {
    const char* v = tok[2 + (set ? 2 * j : j)];
    vr[j] = (fmi2ValueReference)strtoul(v, NULL, 10);
    if (!set) continue;
    const char* x = tok[3 + 2 * j];
    if (type == 'r') r[j] = strtod(x, NULL);
    if (type == 'i') k[j] = (fmi2Integer)strtol(x, NULL, 10);
    if (type == 'b') b[j] = (fmi2Boolean)strtol(x, NULL, 10);
    if (type == 's') s[j] = str_arg(x, &ok);
  }
  if (!ok) return fail(line, "bad string argument");
  fmi2Status st = fmi2Error;
  Lib* L = in->lib;
  if (set) {
    if (type == 'r') st = L->set_real(in->c, vr, n, r);
    if (type == 'i') st = L->set_integer(in->c, vr, n, k);
    if (type == 'b') st = L->set_boolean(in->c, vr, n, b);
    if (type == 's') st = L->set_string(in->c, vr, n, s);
  } else {
    if (type == 'r') st = L->get_real(in->c, vr, n, r);
    if (type == 'i') st = L->get_integer(in->c, vr, n, k);
    if (type == 'b') st = L->get_boolean(in->c, vr, n, b);
    if (type == 's') st = L->get_string(in->c, vr, n, s);
    if (st <= fmi2Warning) {
      for (size_t j = 0; j < n; ++j) {
        printf("= %u ", (unsigned)vr[j]);
        if (type == 'r') printf("%.17g", r[j]);
        if (type == 'i') printf("%d", (int)k[j]);
        if (type == 'b') printf("%d", (int)b[j]);
        if (type == 's') {
          if (s[j])
            print_hex((const unsigned char*)s[j], strlen(s[j]));
          else
            printf("null");
        }
        printf("\n");
      }
    }
  }
  done(cmd, i, st);
  if (set && type == 's')
    for (size_t j = 0; j < n; ++j) free((void*)s[j]);
  free(vr);
  free(r);
  free(k);
  free(b);
  free(s);
  return 0;
}

static int command(int line, char** tok, int ntok) {
  const char* cmd = tok[0];
  if (strcmp(cmd, "echo") == 0) {
    printf("echo %s\n", ntok > 1 ? tok[1] : "");
    fflush(stdout);
    return 0;
  }
  if (ntok < 2) return fail(line, "missing slot");
  int a = slot(tok[1]);
  if (a < 0) return fail(line, "bad slot");
  printf(">");
  for (int j = 0; j < ntok; ++j) printf(" %.200s", tok[j]);
  printf("\n");
  fflush(stdout);
  if (strcmp(cmd, "load") == 0) {
    if (ntok != 3) return fail(line, "load L PATH");
    load(a, tok[2]);
    return 0;
  }
  if (strcmp(cmd, "dlclose") == 0) {
    int r = libs[a].h ? dlclose(libs[a].h) : -1;
    libs[a].h = NULL;
    printf("< dlclose %d rc=%d\n", a, r);
    fflush(stdout);
    return 0;
  }
  if (strcmp(cmd, "buf") == 0) {
    if (ntok != 3) return fail(line, "buf B HEX");
    size_t n = 0;
    unsigned char* d = unhex(tok[2], &n);
    if (!d) return fail(line, "bad hex");
    free(bufs[a].data);
    bufs[a].data = d;
    bufs[a].size = n;
    return 0;
  }
  if (strcmp(cmd, "half") == 0) {
    bufs[a].size /= 2;
    printf("< half %d size=%zu\n", a, bufs[a].size);
    fflush(stdout);
    return 0;
  }
  if (strcmp(cmd, "flip") == 0 && ntok == 3) {
    if (bufs[a].size) bufs[a].data[strtoul(tok[2], NULL, 10) % bufs[a].size] ^= 0xff;
    printf("< flip %d\n", a);
    fflush(stdout);
    return 0;
  }
  if (strcmp(cmd, "inst") == 0) {
    if (ntok != 8) return fail(line, "inst I L NAME GUID URI VISIBLE LOGGING");
    int l = slot(tok[2]);
    if (l < 0 || !libs[l].h) return fail(line, "library not loaded");
    int ok1, ok2, ok3;
    char* name = str_arg(tok[3], &ok1);
    char* guid = str_arg(tok[4], &ok2);
    char* uri = str_arg(tok[5], &ok3);
    if (!(ok1 && ok2 && ok3)) return fail(line, "bad string argument");
    insts[a].lib = &libs[l];
    insts[a].c = libs[l].instantiate(name, fmi2CoSimulation, guid, uri, &callbacks,
                                     (fmi2Boolean)atoi(tok[6]), (fmi2Boolean)atoi(tok[7]));
    printf("< inst %d ptr=%d\n", a, insts[a].c != NULL);
    fflush(stdout);
    free(name);
    free(guid);
    free(uri);
    return 0;
  }
  Inst* in = &insts[a];
  if (!in->c) { /* fmi2Instantiate returned NULL (or never ran) for this slot */
    printf("< %s %d skipped no-instance\n", cmd, a);
    fflush(stdout);
    return 0;
  }
  Lib* L = in->lib;
  if (strcmp(cmd, "free") == 0) {
    L->free_instance(in->c);
    in->c = NULL;
    printf("< free %d\n", a);
    fflush(stdout);
    return 0;
  }
  if (strcmp(cmd, "debug") == 0 && ntok == 3) {
    done(cmd, a, L->debug(in->c, (fmi2Boolean)atoi(tok[2]), 0, NULL));
    return 0;
  }
  if (strcmp(cmd, "setup") == 0 && ntok == 3) {
    done(cmd, a, L->setup(in->c, fmi2False, 0.0, strtod(tok[2], NULL), fmi2False, 0.0));
    return 0;
  }
  if (strcmp(cmd, "enter") == 0) return done(cmd, a, L->enter(in->c)), 0;
  if (strcmp(cmd, "exit") == 0) return done(cmd, a, L->exit_init(in->c)), 0;
  if (strcmp(cmd, "term") == 0) return done(cmd, a, L->terminate(in->c)), 0;
  if (strcmp(cmd, "reset") == 0) return done(cmd, a, L->reset(in->c)), 0;
  if (strlen(cmd) == 4 && (strncmp(cmd, "set", 3) == 0 || strncmp(cmd, "get", 3) == 0) &&
      strchr("ribs", cmd[3]))
    return values(line, cmd, in, a, tok, ntok);
  if (strcmp(cmd, "step") == 0 && ntok == 4) {
    done(cmd, a, L->do_step(in->c, strtod(tok[2], NULL), strtod(tok[3], NULL), fmi2True));
    return 0;
  }
  if (strcmp(cmd, "run") == 0 && ntok >= 5) {
    long steps = atol(tok[2]);
    double t0 = strtod(tok[3], NULL), h = strtod(tok[4], NULL);
    size_t n = (size_t)(ntok - 5);
    fmi2ValueReference* vr = calloc(n + 1, sizeof *vr);
    fmi2Real* r = calloc(n + 1, sizeof *r);
    for (size_t j = 0; j < n; ++j) vr[j] = (fmi2ValueReference)strtoul(tok[5 + j], NULL, 10);
    fmi2Status st = fmi2OK;
    long k = 0;
    for (; k < steps; ++k) {
      st = L->do_step(in->c, t0 + (double)k * h, h, fmi2True);
      if (st > fmi2Warning) break;
      st = L->get_real(in->c, vr, n, r);
      if (st > fmi2Warning) break;
      printf("@ %ld", k);
      for (size_t j = 0; j < n; ++j) printf(" %.17g", r[j]);
      printf("\n");
    }
    printf("< run %d status=%d at=%ld\n", a, (int)st, k);
    fflush(stdout);
    free(vr);
    free(r);
    return 0;
  }
  if (ntok < 3) return fail(line, "missing argument");
  int s = slot(tok[2]);
  if (s < 0) return fail(line, "bad slot");
  if (strcmp(cmd, "getstate") == 0) return done(cmd, a, L->get_state(in->c, &states[s])), 0;
  if (strcmp(cmd, "setstate") == 0) return done(cmd, a, L->set_state(in->c, states[s])), 0;
  if (strcmp(cmd, "freestate") == 0) {
    done(cmd, a, L->free_state(in->c, &states[s]));
    states[s] = NULL;
    return 0;
  }
  if (ntok < 4) return fail(line, "missing argument");
  int b = slot(tok[3]);
  if (b < 0) return fail(line, "bad slot");
  if (strcmp(cmd, "ser") == 0) {
    size_t size = 0;
    fmi2Status st = L->state_size(in->c, states[s], &size);
    printf("= size %zu\n", size);
    if (st <= fmi2Warning) {
      free(bufs[b].data);
      bufs[b].data = calloc(size + 1, 1);
      bufs[b].size = size;
      st = L->serialize(in->c, states[s], (fmi2Byte*)bufs[b].data, size);
      printf("= bytes ");
      print_hex(bufs[b].data, size);
      printf("\n");
    }
    done(cmd, a, st);
    return 0;
  }
  if (strcmp(cmd, "deser") == 0) {
    /* deser I B S */
    int sb = s, ss = b;
    done(cmd, a,
         L->deserialize(in->c, (const fmi2Byte*)bufs[sb].data, bufs[sb].size, &states[ss]));
    return 0;
  }
  return fail(line, "unknown command");
}

int main(int argc, char** argv) {
  if (argc != 2) {
    fprintf(stderr, "usage: %s SCRIPT|-\n", argv[0]);
    return 1;
  }
  FILE* f = strcmp(argv[1], "-") == 0 ? stdin : fopen(argv[1], "r");
  if (!f) {
    perror(argv[1]);
    return 1;
  }
  size_t cap = 1 << 16;
  char* linebuf = malloc(cap);
  int line = 0;
  char* tok[MAXTOK];
  ssize_t got;
  while ((got = getline(&linebuf, &cap, f)) >= 0) {
    ++line;
    char* hash = strchr(linebuf, '#');
    if (hash) *hash = 0;
    int ntok = 0;
    for (char* t = strtok(linebuf, " \t\r\n"); t && ntok < MAXTOK; t = strtok(NULL, " \t\r\n"))
      tok[ntok++] = t;
    if (ntok == 0) continue;
    if (command(line, tok, ntok)) return 1;
  }
  printf("end\n");
  fflush(stdout);
  free(linebuf);
  return 0;
}
