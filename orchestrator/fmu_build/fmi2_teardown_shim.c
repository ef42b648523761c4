/* vargain's FMI 2.0 front library for pythonfmu FMUs (Linux).
 *
 * This library is what a pythonfmu FMU's binaries/linux64/<modelIdentifier>.so is;
 * pythonfmu 0.7's stock export library sits beside it as libpythonfmu-export.so,
 * unchanged.  The front library loads the stock one, forwards every fmi2 function to
 * it, and answers in the front whatever the stock library would crash on or report
 * wrongly (docs/fmus.md, "Native teardown" and "The front library"):
 *
 *  1. one copy of the stock library per process.  glibc never unloads a library with
 *     STB_GNU_UNIQUE symbols, and a library loaded from a new path is a new copy, so
 *     a host that extracts the FMU to a fresh folder per run (fmpy.simulate_fmu) would
 *     gain a copy per run.  The stock library is loaded from a per-user cache path
 *     named by its SHA-256 (the digest is compiled in by `vargain build`; the file is
 *     hashed before it is trusted and written atomically), so every extraction of
 *     every FMU with the same pythonfmu binary shares one copy.  Where the cache cannot
 *     be written, the FMU's own copy is loaded (a copy per folder, as before).
 *  2. teardown order.  PySlaveInstance.cpp holds the interpreter state in a
 *     namespace-scope `std::shared_ptr<PyState> pyState` and also resets it from an ELF
 *     destructor (onLibraryUnload -> finalizePythonInterpreter).  At exit() the
 *     shared_ptr's static destructor (registered with __cxa_atexit when the stock
 *     library loaded) runs first and frees its control block; _dl_fini then runs
 *     onLibraryUnload, which writes into the freed block (glibc: "corrupted
 *     double-linked list", exit status 134).  Right after the stock library's first
 *     load, the stock library's own finalizePythonInterpreter() is registered as an exit
 *     handler (without a DSO handle, so no dlclose runs it early, and pointing into the
 *     never-unloaded stock copy, so it outlives this library): exit handlers run last
 *     in, first out, so it resets the shared_ptr while it is alive and the two later
 *     steps find it empty.  This library itself can therefore be unloaded.
 *  3. messages as data.  pythonfmu passes each log message as the printf format with
 *     no arguments; every message reaches the host's logger as a format whose only
 *     conversions are "%%", so that the host's printf reads no argument (to_host).  The
 *     front keeps pythonfmu's logging on and filters itself: fmi2Warning or worse
 *     always reaches the host, the rest only while the host asked for debug logging
 *     (and, if it named categories, only those).
 *  4. arguments, call sequence and lost instances.  fmi2Instantiate refuses bad
 *     arguments (NULL callbacks or logger, NULL or empty instance name, a NULL or
 *     foreign GUID, a resource location that is not a file: URI of this FMU's resources
 *     folder, model exchange) with NULL and a message.  Every other call is checked
 *     before it is forwarded: an fmi2Component this library did not create, NULL
 *     arrays, NULL or foreign FMU states, too small serialization buffers, strings that
 *     are NULL or not UTF-8, and calls out of the FMI 2.0 co-simulation call sequence
 *     (a state mask per function, as in the Reference FMUs' fmi2Functions.c) are
 *     answered with fmi2Error and a message naming the call.  pythonfmu can only
 *     report a Python exception as fmi2Fatal: when the instance logged an fmi2Error
 *     message during the call (the vargain adapter always does so before it fails a
 *     call on purpose, and keeps the instance usable), the call returns fmi2Error.  An
 *     fmi2Fatal without such a message means pythonfmu released the instance's Python
 *     objects: the instance is marked lost, every later call on it is answered with
 *     fmi2Error, and fmi2FreeInstance frees only the front's record (pythonfmu would
 *     release the objects a second time; the lost instance is leaked instead).
 *
 * If the stock library cannot be loaded (typically: a C host that did not preload
 * libpython), fmi2Instantiate reports why through the host's logger and returns NULL.
 *
 * Built by `vargain build` with the C compiler against the FMI 2.0 headers that fmpy
 * ships (orchestrator/fmu_build/native.py, which defines VARGAIN_STOCK_SHA256).
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <fcntl.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "fmi2Functions.h"

#ifndef VARGAIN_STOCK_LIBRARY
#define VARGAIN_STOCK_LIBRARY "libpythonfmu-export.so"
#endif
#ifndef VARGAIN_STOCK_SHA256 /* hex digest of the stock library the FMU ships */
#define VARGAIN_STOCK_SHA256 ""
#endif

static void* stock = NULL;
static char load_error[8192] = "";
/* Which stock copy was loaded (for messages): the cache path or the FMU's own. */
static char stock_path[4200] = "";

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

/* ---------------------------------------------------------------- SHA-256 (FIPS 180-4) */
typedef struct {
  uint32_t h[8];
  uint64_t n;
  unsigned char buf[64];
  size_t used;
} sha256_ctx;

static const uint32_t sha256_k[64] = {
    0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4,
    0xab1c5ed5, 0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe,
    0x9bdc06a7, 0xc19bf174, 0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f,
    0x4a7484aa, 0x5cb0a9dc, 0x76f988da, 0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7,
    0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967, 0x27b70a85, 0x2e1b2138, 0x4d2c6dfc,
    0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85, 0xa2bfe8a1, 0xa81a664b,
    0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070, 0x19a4c116,
    0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
    0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7,
    0xc67178f2};

#define ROR(x, n) (((x) >> (n)) | ((x) << (32 - (n))))

static void sha256_block(sha256_ctx* s, const unsigned char* p) {
  uint32_t w[64], a, b, c, d, e, f, g, h;
  for (int i = 0; i < 16; ++i)
    w[i] = (uint32_t)p[4 * i] << 24 | (uint32_t)p[4 * i + 1] << 16 |
           (uint32_t)p[4 * i + 2] << 8 | (uint32_t)p[4 * i + 3];
  for (int i = 16; i < 64; ++i) {
    uint32_t s0 = ROR(w[i - 15], 7) ^ ROR(w[i - 15], 18) ^ (w[i - 15] >> 3);
    uint32_t s1 = ROR(w[i - 2], 17) ^ ROR(w[i - 2], 19) ^ (w[i - 2] >> 10);
    w[i] = w[i - 16] + s0 + w[i - 7] + s1;
  }
  a = s->h[0], b = s->h[1], c = s->h[2], d = s->h[3];
  e = s->h[4], f = s->h[5], g = s->h[6], h = s->h[7];
  for (int i = 0; i < 64; ++i) {
    uint32_t t1 = h + (ROR(e, 6) ^ ROR(e, 11) ^ ROR(e, 25)) + ((e & f) ^ (~e & g)) +
                  sha256_k[i] + w[i];
    uint32_t t2 = (ROR(a, 2) ^ ROR(a, 13) ^ ROR(a, 22)) + ((a & b) ^ (a & c) ^ (b & c));
    h = g, g = f, f = e, e = d + t1, d = c, c = b, b = a, a = t1 + t2;
  }
  s->h[0] += a, s->h[1] += b, s->h[2] += c, s->h[3] += d;
  s->h[4] += e, s->h[5] += f, s->h[6] += g, s->h[7] += h;
}

static void sha256_init(sha256_ctx* s) {
  static const uint32_t h0[8] = {0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a,
                                 0x510e527f, 0x9b05688c, 0x1f83d9ab, 0x5be0cd19};
  memcpy(s->h, h0, sizeof h0);
  s->n = 0;
  s->used = 0;
}

static void sha256_update(sha256_ctx* s, const unsigned char* p, size_t len) {
  s->n += len;
  while (len > 0) {
    size_t take = 64 - s->used < len ? 64 - s->used : len;
    memcpy(s->buf + s->used, p, take);
    s->used += take, p += take, len -= take;
    if (s->used == 64) sha256_block(s, s->buf), s->used = 0;
  }
}

static void sha256_hex(sha256_ctx* s, char out[65]) {
  uint64_t bits = s->n * 8;
  unsigned char pad = 0x80, zero = 0, len[8];
  sha256_update(s, &pad, 1);
  while (s->used != 56) sha256_update(s, &zero, 1);
  for (int i = 0; i < 8; ++i) len[i] = (unsigned char)(bits >> (56 - 8 * i));
  sha256_update(s, len, 8);
  for (int i = 0; i < 32; ++i)
    snprintf(out + 2 * i, 3, "%02x", (unsigned)(s->h[i / 4] >> (24 - 8 * (i % 4))) & 0xffu);
}

/* The whole file (caller frees), or NULL. */
static unsigned char* read_file(const char* path, size_t* size) {
  int fd = open(path, O_RDONLY | O_CLOEXEC);
  if (fd < 0) return NULL;
  struct stat st;
  unsigned char* data = NULL;
  if (fstat(fd, &st) == 0 && S_ISREG(st.st_mode) && st.st_size > 0 &&
      (data = (unsigned char*)malloc((size_t)st.st_size))) {
    size_t got = 0;
    while (got < (size_t)st.st_size) {
      ssize_t r = read(fd, data + got, (size_t)st.st_size - got);
      if (r <= 0) break;
      got += (size_t)r;
    }
    if (got != (size_t)st.st_size) free(data), data = NULL;
    *size = got;
  }
  close(fd);
  return data;
}

static int file_sha256(const char* path, char hex[65]) {
  size_t n = 0;
  unsigned char* data = read_file(path, &n);
  if (!data) return 0;
  sha256_ctx s;
  sha256_init(&s);
  sha256_update(&s, data, n);
  sha256_hex(&s, hex);
  free(data);
  return 1;
}

/* ---------------------------------------------------------------- loading the stock library */
static int mkdirs(char* path) { /* mkdir -p, mode 0700; path is modified and restored */
  for (char* p = path + 1; *p; ++p) {
    if (*p != '/') continue;
    *p = '\0';
    int ok = mkdir(path, 0700) == 0 || errno == EEXIST;
    *p = '/';
    if (!ok) return 0;
  }
  return mkdir(path, 0700) == 0 || errno == EEXIST;
}

/* The per-user cache copy of the stock library named by its digest: "" if unusable.
 * $VARGAIN_PYTHONFMU_CACHE, else $XDG_CACHE_HOME/vargain/pythonfmu, else
 * ~/.cache/vargain/pythonfmu; then <sha256>/libpythonfmu-export.so. */
static int cache_path(const char* digest, char* out, size_t size) {
  const char* dir = getenv("VARGAIN_PYTHONFMU_CACHE");
  const char* xdg = getenv("XDG_CACHE_HOME");
  const char* home = getenv("HOME");
  int n;
  if (dir && *dir)
    n = snprintf(out, size, "%s/%s", dir, digest);
  else if (xdg && *xdg == '/')
    n = snprintf(out, size, "%s/vargain/pythonfmu/%s", xdg, digest);
  else if (home && *home == '/')
    n = snprintf(out, size, "%s/.cache/vargain/pythonfmu/%s", home, digest);
  else
    return 0;
  return n > 0 && (size_t)n < size;
}

/* Copy src to the cache file dst atomically (a unique temporary name, then rename). */
static int install_copy(const char* src, const char* dst, const char* digest) {
  size_t n = 0;
  unsigned char* data = read_file(src, &n);
  if (!data) return 0;
  char tmp[4300];
  snprintf(tmp, sizeof tmp, "%s.%ld.%lx.part", dst, (long)getpid(),
           (unsigned long)(uintptr_t)&n ^ (unsigned long)pthread_self());
  int ok = 0, fd = open(tmp, O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0500);
  if (fd >= 0) {
    size_t put = 0;
    while (put < n) {
      ssize_t w = write(fd, data + put, n - put);
      if (w <= 0) break;
      put += (size_t)w;
    }
    ok = put == n && fsync(fd) == 0;
    ok = close(fd) == 0 && ok;
    char hex[65];
    ok = ok && file_sha256(tmp, hex) && strcmp(hex, digest) == 0 && rename(tmp, dst) == 0;
    if (!ok) unlink(tmp);
  }
  free(data);
  return ok;
}

/* Load the stock library: the cache copy named by the digest if possible, else `own`. */
static void* open_stock(const char* own) {
  const int flags = RTLD_NOW | RTLD_LOCAL | RTLD_NODELETE;
  const char* digest = VARGAIN_STOCK_SHA256;
  char dir[4096], cached[4200];
  if (strlen(digest) == 64 && cache_path(digest, dir, sizeof dir)) {
    snprintf(cached, sizeof cached, "%s/%s", dir, VARGAIN_STOCK_LIBRARY);
    void* h = dlopen(cached, flags | RTLD_NOLOAD); /* already loaded in this process */
    if (!h) {
      char hex[65];
      int good = file_sha256(cached, hex) && strcmp(hex, digest) == 0;
      if (!good && file_sha256(own, hex) && strcmp(hex, digest) == 0 && mkdirs(dir))
        good = install_copy(own, cached, digest);
      if (good) h = dlopen(cached, flags);
    }
    if (h) {
      snprintf(stock_path, sizeof stock_path, "%s", cached);
      return h;
    }
  }
  snprintf(stock_path, sizeof stock_path, "%s", own);
  char hex[65];
  if (strlen(digest) == 64 && !(file_sha256(own, hex) && strcmp(hex, digest) == 0)) {
    snprintf(load_error, sizeof load_error,
             "the pythonfmu library %s is damaged: its SHA-256 is %s, the FMU was built with "
             "%s; extract the FMU again",
             own, file_sha256(own, hex) ? hex : "(unreadable)", digest);
    return NULL;
  }
  return dlopen(own, flags);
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
  /* Was this copy of the stock library loaded before (by another FMU or extraction)? */
  char cached[4200] = "", cdir[4096];
  int first = 1;
  if (strlen(VARGAIN_STOCK_SHA256) == 64 && cache_path(VARGAIN_STOCK_SHA256, cdir, sizeof cdir)) {
    snprintf(cached, sizeof cached, "%s/%s", cdir, VARGAIN_STOCK_LIBRARY);
    void* h = dlopen(cached, RTLD_NOW | RTLD_LOCAL | RTLD_NOLOAD);
    if (h) first = 0, dlclose(h);
  }
  stock = open_stock(path);
  if (!stock && !load_error[0]) {
    const char* why = dlerror();
    snprintf(load_error, sizeof load_error,
             "cannot load the pythonfmu library %s: %s%s", stock_path, why ? why : "?",
             (why && strstr(why, "undefined symbol") && strstr(why, "Py"))
                 ? " (a C host must load libpython first, e.g. "
                   "LD_PRELOAD=/path/to/libpython3.X.so; see the FMU's documentation)"
                 : "");
  }
  if (!stock) return;
#define VARGAIN_RESOLVE(name) p_##name = (name##TYPE*)dlsym(stock, #name);
  VARGAIN_FMI2_FUNCTIONS(VARGAIN_RESOLVE)
  /* After the stock library's static initializers, so it runs before its static
   * destructors; no DSO handle, so dlclose of this library never runs it; once per
   * stock copy (the FMU's own copy is new each time it is loaded). */
  void (*finalize)(void) = (void (*)(void))dlsym(stock, "finalizePythonInterpreter");
  extern int __cxa_atexit(void (*)(void*), void*, void*);
  if (finalize && (first || strcmp(stock_path, cached) != 0))
    __cxa_atexit((void (*)(void*))(void*)finalize, NULL, NULL);
}

/* ---------------------------------------------------------------- instances */
/* Call-sequence states of FMI 2.0 co-simulation (the front never sees the others). */
enum {
  ST_INSTANTIATED = 1,
  ST_INITIALIZATION = 2,
  ST_STEP_COMPLETE = 4,
  ST_TERMINATED = 8,
  ST_ANY = 15
};

static const char* state_name(int s) {
  switch (s) {
    case ST_INSTANTIATED: return "Instantiated";
    case ST_INITIALIZATION: return "InitializationMode";
    case ST_STEP_COMPLETE: return "StepComplete (initialized)";
    case ST_TERMINATED: return "Terminated";
    default: return "?";
  }
}

typedef struct front_state { /* an FMU state handed out by the stock library */
  fmi2FMUstate state;
  struct front_instance* owner;
  int phase; /* the call-sequence state it was taken in (0: read from bytes, unknown) */
  struct front_state* next;
} front_state;

typedef struct front_instance {
  fmi2CallbackFunctions host;
  fmi2CallbackFunctions stock;
  char* name;
  fmi2Boolean host_logging;
  size_t n_categories;
  char** categories;
  fmi2Component component;
  int state;
  const char* lost;  /* the call that returned a real fmi2Fatal (only FreeInstance is allowed) */
  int call_errors;   /* fmi2Error messages logged during the current call */
  int deliberate;    /* the current call failed on purpose (an error was logged) */
  struct front_instance* next;
} front_instance;

static pthread_mutex_t registry_lock = PTHREAD_MUTEX_INITIALIZER;
static front_instance* instances = NULL;
static front_state* states = NULL;

static front_instance* find_instance(fmi2Component c) {
  if (!c) return NULL;
  pthread_mutex_lock(&registry_lock);
  front_instance* it = instances;
  while (it && it->component != c) it = it->next;
  pthread_mutex_unlock(&registry_lock);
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

/* Hand `message`, a printf format without arguments (pythonfmu's convention), to the
 * host's logger as data.  It is rendered as printf would render it with no arguments,
 * except that a conversion that would read an argument is kept as text: "%%" stays
 * one '%' (the vargain adapter escapes its messages so), any other '%' is a literal
 * '%' (pythonfmu's Fatal report repeats an exception's text, e.g. the bytes of a
 * garbage state).  The host gets that text as a format in which each '%' is written
 * "%%", with no arguments: its printf reads no argument, a host that formats (a C
 * vfprintf logger, fmpy's default logger) prints the text exactly, and a host that
 * cannot format varargs (a ctypes logger) still reads it, with "%%" for '%'.
 * (("%s", text) would be as safe for C hosts, but such a host would read only "%s".) */
static void to_host(const fmi2CallbackFunctions* host, fmi2String name, fmi2Status status,
                    fmi2String category, const char* message) {
  if (!message) message = "";
  size_t n = 0;
  for (const char* p = message; *p; ++p) n += *p == '%' ? 2 : 1;
  char small[2048];
  char* text = n < sizeof small ? small : (char*)malloc(n + 1);
  if (!text) {
    host->logger(host->componentEnvironment, name, status, category,
                 "(a message that could not be copied: out of memory)");
    return;
  }
  char* q = text;
  for (const char* p = message; *p; ++p) {
    if (*p == '%') {
      *q++ = '%';
      if (p[1] == '%') ++p; /* "%%": one literal '%' */
    }
    *q++ = *p;
  }
  *q = '\0';
  host->logger(host->componentEnvironment, name, status, category, text);
  if (text != small) free(text);
}

/* A message of the front itself, with the declared categories. */
static void front_log(const fmi2CallbackFunctions* host, const char* name, fmi2Status status,
                      const char* fmt, ...) {
  if (!host || !host->logger) return;
  char text[2048];
  va_list ap;
  va_start(ap, fmt);
  vsnprintf(text, sizeof text, fmt, ap);
  va_end(ap);
  to_host(host, name ? name : "?", status,
          status >= fmi2Error ? "logStatusError"
          : status == fmi2Warning ? "logStatusWarning" : "logInfo",
          text);
}

/* The stock library's logger: pythonfmu passes each message as the format string, with
 * no arguments (the text of a Python exception, state bytes included).  It reaches the
 * host as data (to_host), never as a format. */
static void front_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                         fmi2String category, fmi2String message, ...) {
  front_instance* inst = (front_instance*)env;
  if (!inst || !inst->host.logger) return;
  if (status == fmi2Error) inst->call_errors += 1;
  if (status == fmi2Fatal && inst->call_errors > 0) {
    /* pythonfmu's report of the exception with which the adapter failed the call on
     * purpose, after logging the reason itself: an fmi2Error trace, debug logging only. */
    inst->deliberate = 1;
    status = fmi2Error;
    if (!inst->host_logging) return;
  }
  if (!wanted(inst, status, category)) return;
  to_host(&inst->host, name, status, category, message);
}

/* The instance of `c` if the call may be forwarded, else NULL (after logging why). */
static front_instance* begin(fmi2Component c, const char* call, int mask) {
  front_instance* inst = find_instance(c);
  if (!inst) return NULL; /* not ours (garbage, freed, another FMU's): no logger known */
  if (inst->lost) {
    front_log(&inst->host, inst->name, fmi2Error,
              "%s refused: instance '%s' is lost after fmi2Fatal in %s; only "
              "fmi2FreeInstance is allowed",
              call, inst->name, inst->lost);
    return NULL;
  }
  if (!(inst->state & mask)) {
    front_log(&inst->host, inst->name, fmi2Error,
              "%s is not allowed in state %s (FMI 2.0 co-simulation call sequence)", call,
              state_name(inst->state));
    return NULL;
  }
  inst->call_errors = 0;
  inst->deliberate = 0;
  return inst;
}

/* The status of a forwarded call as the host sees it (see 4. above). */
static fmi2Status finish(front_instance* inst, const char* call, fmi2Status s) {
  if (s != fmi2Fatal) return s;
  if (inst->deliberate || inst->call_errors > 0) return fmi2Error;
  inst->lost = call;
  front_log(&inst->host, inst->name, fmi2Fatal,
            "instance '%s' is lost after fmi2Fatal in %s; only fmi2FreeInstance is allowed",
            inst->name, call);
  return fmi2Fatal;
}

static fmi2Status refuse(front_instance* inst, const char* fmt, ...) {
  char text[2048];
  va_list ap;
  va_start(ap, fmt);
  vsnprintf(text, sizeof text, fmt, ap);
  va_end(ap);
  front_log(&inst->host, inst->name, fmi2Error, "%s", text);
  return fmi2Error;
}

/* ---------------------------------------------------------------- FMU states */
static void add_state(front_instance* inst, fmi2FMUstate s, int phase) {
  front_state* rec = (front_state*)calloc(1, sizeof *rec);
  if (!rec) return;
  rec->state = s;
  rec->owner = inst;
  rec->phase = phase;
  pthread_mutex_lock(&registry_lock);
  rec->next = states;
  states = rec;
  pthread_mutex_unlock(&registry_lock);
}

/* The call-sequence state a live state `s` of this FMU (this library) was taken in: 0 if
 * unknown (read from bytes), -1 if `s` is not such a state. */
static int state_phase(fmi2FMUstate s) {
  if (!s) return -1;
  pthread_mutex_lock(&registry_lock);
  front_state* it = states;
  while (it && it->state != s) it = it->next;
  int phase = it ? it->phase : -1;
  pthread_mutex_unlock(&registry_lock);
  return phase;
}

static int known_state(fmi2FMUstate s) { return state_phase(s) >= 0; }

static void remove_state(fmi2FMUstate s) {
  pthread_mutex_lock(&registry_lock);
  front_state** at = &states;
  while (*at && (*at)->state != s) at = &(*at)->next;
  front_state* rec = *at;
  if (rec) *at = rec->next;
  pthread_mutex_unlock(&registry_lock);
  free(rec);
}

/* Detach the states of `inst` from the registry; returns them as a list. */
static front_state* take_states(front_instance* inst) {
  front_state *mine = NULL, **at = &states;
  pthread_mutex_lock(&registry_lock);
  while (*at) {
    front_state* rec = *at;
    if (rec->owner == inst) {
      *at = rec->next;
      rec->next = mine;
      mine = rec;
    } else {
      at = &rec->next;
    }
  }
  pthread_mutex_unlock(&registry_lock);
  return mine;
}

#define REFUSE_STATE(inst, call, s)                                                    \
  if (!known_state(s))                                                                 \
    return refuse(inst, "%s: FMUstate %p is not a state of this FMU (one that "       \
                  "fmi2GetFMUstate or fmi2DeSerializeFMUstate of one of its instances " \
                  "returned and that is not freed)", call, (void*)(s));

/* ---------------------------------------------------------------- checks */
/* Is `s` well-formed UTF-8 (no overlong forms, no surrogates, <= U+10FFFF)? */
static int valid_utf8(const unsigned char* s) {
  while (*s) {
    unsigned c = *s++;
    int extra;
    unsigned cp, min;
    if (c < 0x80) continue;
    if ((c & 0xE0) == 0xC0) extra = 1, cp = c & 0x1F, min = 0x80;
    else if ((c & 0xF0) == 0xE0) extra = 2, cp = c & 0x0F, min = 0x800;
    else if ((c & 0xF8) == 0xF0) extra = 3, cp = c & 0x07, min = 0x10000;
    else return 0;
    for (int i = 0; i < extra; ++i, ++s) {
      if ((*s & 0xC0) != 0x80) return 0;
      cp = cp << 6 | (*s & 0x3F);
    }
    if (cp < min || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) return 0;
  }
  return 1;
}

static int hexval(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

/* The folder of a file: URI (file:///p, file:/p, file://localhost/p), percent-decoded
 * into out; 0 with a reason if it is not one. */
static int uri_folder(const char* uri, char* out, size_t size, const char** why) {
  const char* p;
  if (strncmp(uri, "file://localhost/", 17) == 0) p = uri + 16;
  else if (strncmp(uri, "file:///", 8) == 0) p = uri + 7;
  else if (strncmp(uri, "file:/", 6) == 0 && uri[6] != '/') p = uri + 5;
  else return *why = "it is not a file: URI of a local folder (file:///...)", 0;
  size_t n = 0;
  for (; *p; ++p) {
    char c = *p;
    if (c == '%') {
      int hi = hexval(p[1]), lo = hi < 0 ? -1 : hexval(p[2]);
      if (lo < 0) return *why = "it has an invalid %-escape", 0;
      c = (char)(hi * 16 + lo);
      if (c == '\0') return *why = "it has an escaped NUL byte", 0;
      p += 2;
    }
    if (n + 1 >= size) return *why = "it is too long", 0;
    out[n++] = c;
  }
  while (n > 1 && out[n - 1] == '/') --n;
  out[n] = '\0';
  if (strstr(out, "%20")) return *why = "its folder name contains '%20' (pythonfmu decodes it)", 0;
  return 1;
}

/* Why `folder` is not a pythonfmu FMU's resources folder (NULL if it is one). */
static const char* resources_problem(const char* folder, char* why, size_t size) {
  struct stat st;
  char path[4400];
  if (stat(folder, &st) != 0 || !S_ISDIR(st.st_mode))
    return snprintf(why, size, "the folder %s does not exist", folder), why;
  snprintf(path, sizeof path, "%s/slavemodule.txt", folder);
  FILE* f = fopen(path, "r");
  char module[256] = "";
  if (!f)
    return snprintf(why, size, "%s has no slavemodule.txt (not a pythonfmu FMU's resources)",
                    folder), why;
  if (!fgets(module, sizeof module, f)) module[0] = '\0';
  fclose(f);
  module[strcspn(module, "\r\n")] = '\0';
  snprintf(path, sizeof path, "%s/%s.py", folder, module);
  if (!module[0] || stat(path, &st) != 0)
    return snprintf(why, size, "%s lacks the FMU's entry script %s.py", folder, module), why;
  return NULL;
}

/* Why `guid` is not the GUID of the model description beside `folder` (NULL if it is,
 * or if there is no model description there to compare with). */
static const char* guid_problem(const char* folder, const char* guid, char* why, size_t size) {
  char path[4400];
  snprintf(path, sizeof path, "%s/../modelDescription.xml", folder);
  size_t n = 0;
  char* md = (char*)read_file(path, &n);
  char* text = md ? (char*)realloc(md, n + 1) : NULL;
  if (!text) return free(md), NULL;
  text[n] = '\0';
  const char* at = text;
  while ((at = strstr(at, "guid=\"")) && at > text && !strchr(" \t\r\n", at[-1])) at += 6;
  const char* end = at ? strchr(at + 6, '"') : NULL;
  const char* result = NULL;
  if (end) {
    at += 6;
    size_t len = (size_t)(end - at);
    if (strlen(guid) != len || strncmp(at, guid, len) != 0) {
      snprintf(why, size, "fmuGUID \"%.200s\" is not this FMU's \"%.*s\"", guid, (int)len, at);
      result = why;
    }
  }
  free(text);
  return result;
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
  if (!functions || !functions->logger) return NULL; /* nowhere to say why */
  const char* name = instanceName ? instanceName : "?";
#define VARGAIN_NO(...)                                                          \
  do {                                                                           \
    front_log(functions, name, fmi2Error, "fmi2Instantiate: " __VA_ARGS__);      \
    return NULL;                                                                 \
  } while (0)
  if (!p_fmi2Instantiate)
    VARGAIN_NO("%s", load_error[0] ? load_error : "fmi2Instantiate not found");
  if (!instanceName || !*instanceName) VARGAIN_NO("instanceName must be a non-empty string");
  if (fmuType != fmi2CoSimulation)
    VARGAIN_NO("this FMU supports co-simulation only (fmuType = fmi2CoSimulation)");
  if (!guid) VARGAIN_NO("fmuGUID must not be NULL");
  if (!resources) VARGAIN_NO("fmuResourceLocation must not be NULL");
  char folder[4096], why[4600];
  const char* bad = NULL;
  if (!uri_folder(resources, folder, sizeof folder, &bad))
    VARGAIN_NO("fmuResourceLocation \"%.3000s\" is refused: %s", resources, bad);
  if ((bad = resources_problem(folder, why, sizeof why)))
    VARGAIN_NO("fmuResourceLocation \"%.3000s\" is refused: %s", resources, bad);
  if ((bad = guid_problem(folder, guid, why, sizeof why))) VARGAIN_NO("%s", bad);
#undef VARGAIN_NO
  front_instance* inst = (front_instance*)calloc(1, sizeof *inst);
  char* uri = (char*)malloc(strlen(folder) + 8);
  if (!inst || !uri || !(inst->name = strdup(instanceName))) {
    free(inst ? inst->name : NULL), free(inst), free(uri);
    front_log(functions, name, fmi2Error, "fmi2Instantiate: out of memory");
    return NULL;
  }
  snprintf(uri, strlen(folder) + 8, "file://%s", folder); /* the form pythonfmu parses */
  inst->host = *functions;
  inst->stock = *functions;
  inst->stock.logger = front_logger;
  inst->stock.componentEnvironment = inst;
  inst->host_logging = loggingOn;
  inst->state = ST_INSTANTIATED;
  fmi2Component c =
      p_fmi2Instantiate(instanceName, fmuType, guid, uri, &inst->stock, visible, fmi2True);
  free(uri);
  if (!c) {
    free(inst->name);
    free(inst);
    return NULL;
  }
  inst->component = c;
  pthread_mutex_lock(&registry_lock);
  inst->next = instances;
  instances = inst;
  pthread_mutex_unlock(&registry_lock);
  return c;
}

void fmi2FreeInstance(fmi2Component c) {
  pthread_mutex_lock(&registry_lock);
  front_instance** at = &instances;
  while (*at && (*at)->component != c) at = &(*at)->next;
  front_instance* inst = *at;
  if (inst) *at = inst->next;
  pthread_mutex_unlock(&registry_lock);
  if (!inst) return; /* not ours: nothing to free */
  front_state* mine = take_states(inst);
  while (mine) {
    front_state* next = mine->next;
    if (!inst->lost && p_fmi2FreeFMUstate) p_fmi2FreeFMUstate(c, &mine->state);
    free(mine);
    mine = next;
  }
  /* A lost instance is leaked: pythonfmu would release its Python objects again. */
  if (!inst->lost && p_fmi2FreeInstance) p_fmi2FreeInstance(c); /* may still log via inst */
  clear_categories(inst);
  free(inst->name);
  free(inst);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                               const fmi2String categories[]) {
  front_instance* inst = begin(c, "fmi2SetDebugLogging", ST_ANY);
  if (!inst) return fmi2Error;
  if (n > 0 && !categories)
    return refuse(inst, "fmi2SetDebugLogging: categories is NULL with nCategories = %zu", n);
  for (size_t i = 0; i < n; ++i)
    if (!categories[i]) return refuse(inst, "fmi2SetDebugLogging: category %zu is NULL", i);
  clear_categories(inst);
  inst->host_logging = on;
  if (on && n > 0) {
    inst->categories = (char**)calloc(n, sizeof(char*));
    if (!inst->categories) return refuse(inst, "fmi2SetDebugLogging: out of memory");
    for (size_t i = 0; i < n; ++i) inst->categories[i] = strdup(categories[i]);
    inst->n_categories = n;
  }
  /* pythonfmu keeps forwarding everything; front_logger filters. */
  return finish(inst, "fmi2SetDebugLogging", p_fmi2SetDebugLogging(c, fmi2True, 0, NULL));
}

/* fmi2SetString: every value is UTF-8 text (pythonfmu would fail to decode it). */
static fmi2Status check_strings(front_instance* inst, const fmi2ValueReference vr[], size_t n,
                                const fmi2String value[]) {
  for (size_t i = 0; i < n; ++i) {
    if (!value[i])
      return refuse(inst, "fmi2SetString: the value of value reference %u is NULL", vr[i]);
    if (!valid_utf8((const unsigned char*)value[i]))
      return refuse(inst, "fmi2SetString: the value of value reference %u is not valid UTF-8",
                    vr[i]);
  }
  return fmi2OK;
}

/* fmi2GetFMUstate done with status s: register the new state; a non-NULL *FMUstate was a
 * state to overwrite (FMI 2.0), so the old one is freed. */
static void got_state(front_instance* inst, fmi2Component c, fmi2Status s, fmi2FMUstate old,
                      fmi2FMUstate* FMUstate) {
  if (s > fmi2Warning || !*FMUstate) {
    *FMUstate = old;
    return;
  }
  if (old == *FMUstate) { /* overwritten in place: now a state of the current phase */
    remove_state(old);
    add_state(inst, old, inst->state);
    return;
  }
  if (old) {
    remove_state(old);
    p_fmi2FreeFMUstate(c, &old);
  }
  add_state(inst, *FMUstate, inst->state);
}

/* fmi2SerializeFMUstate: the state's size in *needed; a smaller buffer is refused (pythonfmu
 * would read past the state's bytes for a larger `size`, so it gets *needed). */
static fmi2Status serialized_size(front_instance* inst, fmi2Component c, fmi2FMUstate state,
                                  size_t size, size_t* needed) {
  fmi2Status s = finish(inst, "fmi2SerializeFMUstate",
                        p_fmi2SerializedFMUstateSize(c, state, needed));
  if (s > fmi2Warning) return s;
  if (size < *needed)
    return refuse(inst,
                  "fmi2SerializeFMUstate: the buffer has %zu bytes; the state needs %zu "
                  "(fmi2SerializedFMUstateSize)",
                  size, *needed);
  return fmi2OK;
}

/* One forwarding function: `checks` may refuse (return) before the call, `after` sees the
 * host's status in `s`. */
#define VARGAIN_FORWARD(name, mask, params, args, checks, after)    \
  fmi2Status name params {                                          \
    front_instance* inst = begin(c, #name, mask);                   \
    if (!inst) return fmi2Error;                                    \
    checks;                                                         \
    fmi2Status s = finish(inst, #name, p_##name args);              \
    after;                                                          \
    return s;                                                       \
  }
#define NONE ((void)0)
#define ARRAY(p, n)                                                                   \
  if ((n) > 0 && !(p))                                                              \
    return refuse(inst, "%s: %s is NULL with nvr = %zu", __func__, #p, (size_t)(n));
#define POINTER(p) \
  if (!(p)) return refuse(inst, "%s: %s must not be NULL", __func__, #p);
#define NONZERO(n) \
  if ((n) == 0) return refuse(inst, "%s: %s is 0", __func__, #n);
#define STRINGS(vr, n, value) \
  if (check_strings(inst, vr, n, value) != fmi2OK) return fmi2Error;
#define KNOWN_STATE(state) REFUSE_STATE(inst, __func__, state)
#define MOVE_TO(st) \
  if (s <= fmi2Warning) inst->state = (st);

#define GETTERS (ST_INITIALIZATION | ST_STEP_COMPLETE | ST_TERMINATED)
#define SETTERS (ST_INSTANTIATED | ST_INITIALIZATION | ST_STEP_COMPLETE)

VARGAIN_FORWARD(fmi2SetupExperiment, ST_INSTANTIATED,
                (fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real start,
                 fmi2Boolean stopDef, fmi2Real stop),
                (c, tolDef, tol, start, stopDef, stop), NONE, NONE)
VARGAIN_FORWARD(fmi2EnterInitializationMode, ST_INSTANTIATED, (fmi2Component c), (c), NONE,
                MOVE_TO(ST_INITIALIZATION))
VARGAIN_FORWARD(fmi2ExitInitializationMode, ST_INITIALIZATION, (fmi2Component c), (c), NONE,
                MOVE_TO(ST_STEP_COMPLETE))
VARGAIN_FORWARD(fmi2Terminate, ST_STEP_COMPLETE, (fmi2Component c), (c), NONE,
                MOVE_TO(ST_TERMINATED))
VARGAIN_FORWARD(fmi2Reset, ST_ANY, (fmi2Component c), (c), NONE, MOVE_TO(ST_INSTANTIATED))
VARGAIN_FORWARD(fmi2DoStep, ST_STEP_COMPLETE,
                (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior),
                (c, t, h, noSetPrior), NONE, NONE)
VARGAIN_FORWARD(fmi2GetReal, GETTERS,
                (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real value[]),
                (c, vr, n, value), ARRAY(vr, n) ARRAY(value, n), NONE)
VARGAIN_FORWARD(fmi2GetInteger, GETTERS,
                (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer value[]),
                (c, vr, n, value), ARRAY(vr, n) ARRAY(value, n), NONE)
VARGAIN_FORWARD(fmi2GetBoolean, GETTERS,
                (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean value[]),
                (c, vr, n, value), ARRAY(vr, n) ARRAY(value, n), NONE)
VARGAIN_FORWARD(fmi2GetString, GETTERS,
                (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String value[]),
                (c, vr, n, value), ARRAY(vr, n) ARRAY(value, n), NONE)
VARGAIN_FORWARD(fmi2SetReal, SETTERS,
                (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                 const fmi2Real value[]),
                (c, vr, n, value), ARRAY(vr, n) ARRAY(value, n), NONE)
VARGAIN_FORWARD(fmi2SetInteger, SETTERS,
                (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                 const fmi2Integer value[]),
                (c, vr, n, value), ARRAY(vr, n) ARRAY(value, n), NONE)
VARGAIN_FORWARD(fmi2SetBoolean, SETTERS,
                (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                 const fmi2Boolean value[]),
                (c, vr, n, value), ARRAY(vr, n) ARRAY(value, n), NONE)
VARGAIN_FORWARD(fmi2SetString, SETTERS,
                (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                 const fmi2String value[]),
                (c, vr, n, value), ARRAY(vr, n) ARRAY(value, n) STRINGS(vr, n, value), NONE)
VARGAIN_FORWARD(fmi2GetFMUstate, ST_ANY, (fmi2Component c, fmi2FMUstate* FMUstate),
                (c, FMUstate), POINTER(FMUstate) fmi2FMUstate old = *FMUstate;
                if (old) KNOWN_STATE(old), got_state(inst, c, s, old, FMUstate))
/* A state restores the call-sequence state it was taken in (as the Reference FMUs' copy of
 * the whole instance does): a state taken before initialization initializes again.  The
 * phase of a state read from bytes is not known here: the current one stays. */
VARGAIN_FORWARD(fmi2SetFMUstate, ST_ANY, (fmi2Component c, fmi2FMUstate FMUstate),
                (c, FMUstate), KNOWN_STATE(FMUstate) int phase = state_phase(FMUstate),
                if (phase > 0) MOVE_TO(phase))
VARGAIN_FORWARD(fmi2FreeFMUstate, ST_ANY, (fmi2Component c, fmi2FMUstate* FMUstate),
                (c, FMUstate),
                POINTER(FMUstate) if (!*FMUstate) return fmi2OK; /* FMI: freeing NULL: nothing */
                KNOWN_STATE(*FMUstate) remove_state(*FMUstate),
                if (s <= fmi2Warning) *FMUstate = NULL)
VARGAIN_FORWARD(fmi2SerializedFMUstateSize, ST_ANY,
                (fmi2Component c, fmi2FMUstate FMUstate, size_t* size), (c, FMUstate, size),
                POINTER(size) KNOWN_STATE(FMUstate), NONE)
VARGAIN_FORWARD(fmi2SerializeFMUstate, ST_ANY,
                (fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                 size_t size),
                (c, FMUstate, serializedState, needed),
                POINTER(serializedState) KNOWN_STATE(FMUstate) size_t needed = 0;
                fmi2Status sized = serialized_size(inst, c, FMUstate, size, &needed);
                if (sized != fmi2OK) return sized, NONE)
VARGAIN_FORWARD(fmi2DeSerializeFMUstate, ST_ANY,
                (fmi2Component c, const fmi2Byte serializedState[], size_t size,
                 fmi2FMUstate* FMUstate),
                (c, serializedState, size, FMUstate),
                POINTER(serializedState) POINTER(FMUstate) NONZERO(size) *FMUstate = NULL,
                if (s <= fmi2Warning && *FMUstate) add_state(inst, *FMUstate, 0);
                else *FMUstate = NULL)
VARGAIN_FORWARD(fmi2GetDirectionalDerivative, GETTERS,
                (fmi2Component c, const fmi2ValueReference u[], size_t nu,
                 const fmi2ValueReference z[], size_t nz, const fmi2Real dz[], fmi2Real du[]),
                (c, u, nu, z, nz, dz, du), NONE, NONE)
VARGAIN_FORWARD(fmi2SetRealInputDerivatives, SETTERS,
                (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                 const fmi2Integer order[], const fmi2Real value[]),
                (c, vr, n, order, value), NONE, NONE)
VARGAIN_FORWARD(fmi2GetRealOutputDerivatives, ST_STEP_COMPLETE | ST_TERMINATED,
                (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                 const fmi2Integer order[], fmi2Real value[]),
                (c, vr, n, order, value), NONE, NONE)
VARGAIN_FORWARD(fmi2CancelStep, ST_STEP_COMPLETE, (fmi2Component c), (c), NONE, NONE)
VARGAIN_FORWARD(fmi2GetStatus, ST_STEP_COMPLETE | ST_TERMINATED,
                (fmi2Component c, const fmi2StatusKind k, fmi2Status* value), (c, k, value),
                POINTER(value), NONE)
VARGAIN_FORWARD(fmi2GetRealStatus, ST_STEP_COMPLETE | ST_TERMINATED,
                (fmi2Component c, const fmi2StatusKind k, fmi2Real* value), (c, k, value),
                POINTER(value), NONE)
VARGAIN_FORWARD(fmi2GetIntegerStatus, ST_STEP_COMPLETE | ST_TERMINATED,
                (fmi2Component c, const fmi2StatusKind k, fmi2Integer* value), (c, k, value),
                POINTER(value), NONE)
VARGAIN_FORWARD(fmi2GetBooleanStatus, ST_STEP_COMPLETE | ST_TERMINATED,
                (fmi2Component c, const fmi2StatusKind k, fmi2Boolean* value), (c, k, value),
                POINTER(value), NONE)
VARGAIN_FORWARD(fmi2GetStringStatus, ST_STEP_COMPLETE | ST_TERMINATED,
                (fmi2Component c, const fmi2StatusKind k, fmi2String* value), (c, k, value),
                POINTER(value), NONE)

