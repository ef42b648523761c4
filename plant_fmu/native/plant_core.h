/* C API of the compiled plant core (plant_fmu/native/plant_core.cpp).
 *
 * One implementation of PlantCore.step (plant_fmu/plant.py, the readable Python
 * reference and test oracle) used by both FMU kinds: the pythonfmu plant through
 * its ctypes binding (plant_fmu/native_core.py) and the standalone C plant FMU,
 * which compiles in a model table generated from the URDF at build time
 * (plant_fmu/native/gen_model.py writes `const vg_plant_model <name>`).
 *
 * The robot's numbers (vg_plant_model) are those of pinocchio's model built from
 * the URDF, before payload and friction scaling; the plant's parameters
 * (vg_plant_params) are the fields of plant_fmu.plant.PlantParams.  The core adds
 * the payload as a point mass at the tip and scales the friction itself.
 *
 * Only libc, libm and libstdc++ are needed at run time (pinocchio is compiled in
 * from its headers).  No function here throws, aborts or prints; errors come back
 * as status codes with a message (vg_plant_message or the caller's buffer).  The
 * functions that change a plant or return a status refuse a NULL plant or
 * argument (VG_PLANT_BAD_ARGUMENT); the views and getters need a valid plant.
 */
#ifndef VG_PLANT_CORE_H
#define VG_PLANT_CORE_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

#if defined(__GNUC__)
#define VG_PLANT_API __attribute__((visibility("default")))
#else
#define VG_PLANT_API
#endif

/* Version of this API and of the flat state layout (first entry of the state). */
#define VG_PLANT_API_VERSION 1
/* The stick-slip closed forms cover up to three joints (the robots here). */
#define VG_PLANT_MAX_JOINTS 3
/* Error messages are at most this long (with the terminating NUL). */
#define VG_PLANT_MESSAGE_SIZE 512

/* Joint types (pinocchio JointModelRX, RY, RZ, RevoluteUnaligned). */
enum vg_plant_joint_type
{
  VG_PLANT_JOINT_RX = 0,
  VG_PLANT_JOINT_RY = 1,
  VG_PLANT_JOINT_RZ = 2,
  VG_PLANT_JOINT_REVOLUTE_UNALIGNED = 3
};

/* The robot: the numbers of its pinocchio model (joint j = pinocchio joint j + 1). */
typedef struct vg_plant_model
{
  int n;                                       /* joints, 1..VG_PLANT_MAX_JOINTS */
  int joint_type[VG_PLANT_MAX_JOINTS];         /* enum vg_plant_joint_type */
  int parent[VG_PLANT_MAX_JOINTS];             /* pinocchio parent index (0 = universe) */
  double axis[VG_PLANT_MAX_JOINTS][3];         /* unit axis (REVOLUTE_UNALIGNED only) */
  double placement[VG_PLANT_MAX_JOINTS][12];   /* in the parent: rotation row-major, translation */
  double inertia[VG_PLANT_MAX_JOINTS][13];     /* mass, centre of mass, inertia about it row-major */
  double armature[VG_PLANT_MAX_JOINTS];        /* rotor inertia, kg m^2 */
  double gravity[6];                           /* linear, angular, m/s^2 */
  double viscous[VG_PLANT_MAX_JOINTS];         /* Fv, URDF <dynamics damping>, N m s/rad */
  double coulomb[VG_PLANT_MAX_JOINTS];         /* Fc, URDF <dynamics friction>, N m */
  double tau_max[VG_PLANT_MAX_JOINTS];         /* URDF <limit effort>, N m */
  int tip_joint;                               /* pinocchio joint of the tip frame (1..n) */
  double tip[3];                               /* tip position in that joint's frame, m */
} vg_plant_model;

/* The plant's parameters: the fields of plant_fmu.plant.PlantParams. */
typedef struct vg_plant_params
{
  int substeps;                                     /* RK4 substeps while sliding, >= 1 */
  int friction;                                     /* 0/1: viscous + Coulomb stick-slip */
  int saturation;                                   /* 0/1: clip tau to +-tau_max */
  int quantization;                                 /* 0/1: q_measured in encoder counts */
  double encoder_counts_per_rev[VG_PLANT_MAX_JOINTS]; /* integers >= 1, per joint */
  double payload;                                   /* point mass at the tip, kg, >= 0 */
  double friction_scale;                            /* factor on Fv and Fc, >= 0 */
  double q0[VG_PLANT_MAX_JOINTS];                   /* initial positions, rad (finite) */
  double dq0[VG_PLANT_MAX_JOINTS];                  /* initial velocities, rad/s (finite) */
} vg_plant_params;

/* Status codes. */
enum vg_plant_status
{
  VG_PLANT_OK = 0,
  VG_PLANT_BAD_ARGUMENT = 1, /* a bad parameter, torque, step or state: nothing changed */
  VG_PLANT_NOT_FINITE = 2,   /* the step gave a non-finite q or dq: state kept as before */
  VG_PLANT_FAILED = 3        /* internal error (pinocchio threw, no memory): see the message */
};

typedef struct vg_plant vg_plant;

/* The defaults of PlantParams() (substeps 1, friction and saturation on,
 * quantization off, 1,024,000 counts/rev, no payload, friction_scale 1, q0 = dq0 = 0). */
VG_PLANT_API void vg_plant_default_params(vg_plant_params * params);

/* Check a model and parameters: VG_PLANT_OK, or VG_PLANT_BAD_ARGUMENT with a
 * message in msg (if not NULL) naming the variable, its value and what is allowed,
 * e.g. "payload must be >= 0; got payload=-1".  Joint indices in names are 1-based
 * ("q0[2]"), as the FMU variables. */
VG_PLANT_API int vg_plant_check(
  const vg_plant_model * model, const vg_plant_params * params, char * msg, size_t len);

/* A new plant (vg_plant_check first), reset to q0, dq0; NULL with a message in msg
 * on failure.  The core copies what it needs: model and params may be freed. */
VG_PLANT_API vg_plant * vg_plant_create(
  const vg_plant_model * model, const vg_plant_params * params, char * msg, size_t len);

VG_PLANT_API void vg_plant_free(vg_plant * plant); /* NULL is fine */

/* The plant made again for other parameters (vg_plant_check first): afterwards it
 * is what vg_plant_create(model, params) returns, to the bit, reset to q0, dq0.
 * pinocchio's model and data are reused when model holds the numbers the plant
 * was made from (the payload only changes the tip body's inertia in place), so
 * a sweep over the parameters allocates nothing.  VG_PLANT_BAD_ARGUMENT (message
 * in msg): nothing changed.  VG_PLANT_FAILED: the plant may only be configured
 * again or freed. */
VG_PLANT_API int vg_plant_configure(
  vg_plant * plant, const vg_plant_model * model, const vg_plant_params * params, char * msg,
  size_t len);

/* Back to q0, dq0, t = 0, tau_applied = 0 (PlantCore.reset). */
VG_PLANT_API void vg_plant_reset(vg_plant * plant);

VG_PLANT_API int vg_plant_n(const vg_plant * plant);

/* PlantCore.step: advance from t to t + h with tau (n values) held.  Returns
 * VG_PLANT_OK; VG_PLANT_BAD_ARGUMENT (a tau entry not finite, h not finite > 0:
 * nothing changed); VG_PLANT_NOT_FINITE (the new q or dq is not finite: the state
 * stays the pre-step one, the message names the joint); VG_PLANT_FAILED. */
VG_PLANT_API int vg_plant_step(vg_plant * plant, const double * tau, double h);

/* The message of the last failed call on this plant ("" if none). */
VG_PLANT_API const char * vg_plant_message(const vg_plant * plant);

/* Live views of the state, n values each (valid until vg_plant_free); they are
 * contiguous: vg_plant_dq = vg_plant_q + n, vg_plant_tau_applied = vg_plant_q + 2 n. */
VG_PLANT_API const double * vg_plant_q(const vg_plant * plant);
VG_PLANT_API const double * vg_plant_dq(const vg_plant * plant);
VG_PLANT_API const double * vg_plant_tau_applied(const vg_plant * plant);
VG_PLANT_API double vg_plant_time(const vg_plant * plant);

/* q rounded to the nearest encoder count when quantization is on, else q (n values). */
VG_PLANT_API void vg_plant_q_measured(const vg_plant * plant, double * out);

/* PlantCore.set_state: overwrite q and dq (time kept); VG_PLANT_BAD_ARGUMENT if
 * an entry is not finite (nothing changed). */
VG_PLANT_API int vg_plant_set_joint_state(vg_plant * plant, const double * q, const double * dq);

/* The whole state as a flat array of vg_plant_state_size() doubles (FMU states):
 * [VG_PLANT_API_VERSION, n, t, q[n], dq[n], tau_applied[n], held, held_q[n],
 * held_tau[n]] (held: 1 if the held-at-rest shortcut is armed).  vg_plant_set_state
 * refuses (VG_PLANT_BAD_ARGUMENT, nothing changed) a wrong size, version or n,
 * a non-finite entry or held not 0/1. */
VG_PLANT_API size_t vg_plant_state_size(const vg_plant * plant);
VG_PLANT_API void vg_plant_get_state(const vg_plant * plant, double * out);
VG_PLANT_API int vg_plant_set_state(vg_plant * plant, const double * state, size_t size);

/* sizeof(vg_plant_model) and sizeof(vg_plant_params): bindings check their layout. */
VG_PLANT_API size_t vg_plant_model_size(void);
VG_PLANT_API size_t vg_plant_params_size(void);

/* Rigid-body dynamics of the plant's model (payload included), n values per vector:
 * pinocchio's aba (q'' without friction), crba (M(q), row-major n x n, symmetric) and
 * nonLinearEffects (h = C(q, q') q' + g(q)).  For tests and diagnostics. */
VG_PLANT_API void vg_plant_aba(
  vg_plant * plant, const double * q, const double * v, const double * tau, double * out);
VG_PLANT_API void vg_plant_crba(vg_plant * plant, const double * q, double * out);
VG_PLANT_API void vg_plant_nle(vg_plant * plant, const double * q, const double * v, double * out);

#ifdef __cplusplus
}
#endif

#endif /* VG_PLANT_CORE_H */
