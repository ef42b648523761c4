// Compiled plant core: the one implementation of PlantCore.step behind plant_core.h.
//
// plant_fmu/plant.py is the readable reference and the test oracle; each function
// here names the Python function it implements:
//
//   vg_plant::step          PlantCore.step (saturation clip, blow-up check)
//   vg_plant::smooth        PlantCore._rk4_smooth         (no Coulomb friction)
//   vg_plant::advance       PlantCore._advance_stick_slip (all-sliding substeps,
//                           refinement to h / 4, held-at-rest shortcut)
//   vg_plant::substep       PlantCore._substep_stick_slip
//   vg_plant::select_mode   PlantCore._select_mode        (Karnopp mode selection)
//   vg_plant::rk4_mode      PlantCore._rk4_mode           (frozen-mode RK4)
//   vg_plant::locate_stop   PlantCore._locate_stop        (stop-event location)
//
// Agreement with the Python path is a tested tolerance (tests/plant_fmu/
// test_native_core.py), not bit-identity: the small closed-form solves and the
// matrix-vector products here round differently from numpy's.
//
// The rigid-body dynamics are pinocchio's aba, crba and nonLinearEffects, compiled
// from its headers (header-only: no libpinocchio, run-time needs only libstdc++).
// Compile cost (docs/native.md): pinocchio's algorithms are visitors over a
// boost::variant of joint types, instantiated for every type of the collection.  The
// default collection has 25 types (~185 s and 3.7 GB to compile); the model here
// uses a collection of the four revolute joints the robots are made of (~35 s,
// 1.2 GB), the same algorithms on the same joint types.
//
// Build flags: orchestrator/fmu_build/native.py (-O3, -ffp-contract=off, no
// fast-math) and plant_core.build.toml (include folders, pinocchio's defines).

// pinocchio's Model and Data ask boost::get for the mimic joint, which is not in
// the collection below (the answer is "not one", as it should be): allow the query.
#define BOOST_VARIANT_USE_RELAXED_GET_BY_DEFAULT

#include "plant_core.h"

#include <array>
#include <cmath>
#include <cstdarg>
#include <cstdio>
#include <cstring>
#include <exception>
#include <limits>
#include <new>
#include <string>
#include <utility>

#include <Eigen/Core>

#include "pinocchio/algorithm/aba.hpp"
#include "pinocchio/algorithm/crba.hpp"
#include "pinocchio/algorithm/rnea.hpp"

namespace
{
  // The joint types of the robots (pinocchio's JointCollectionDefaultTpl restricted
  // to the revolute joints about x, y, z and about an arbitrary axis).
  template<typename _Scalar, int _Options>
  struct RevoluteJoints
  {
    typedef _Scalar Scalar;
    static constexpr int Options = _Options;
    typedef pinocchio::JointModelRevoluteTpl<Scalar, Options, 0> JointModelRX;
    typedef pinocchio::JointModelRevoluteTpl<Scalar, Options, 1> JointModelRY;
    typedef pinocchio::JointModelRevoluteTpl<Scalar, Options, 2> JointModelRZ;
    typedef pinocchio::JointModelRevoluteUnalignedTpl<Scalar, Options> JointModelRevoluteUnaligned;
    typedef pinocchio::JointDataRevoluteTpl<Scalar, Options, 0> JointDataRX;
    typedef pinocchio::JointDataRevoluteTpl<Scalar, Options, 1> JointDataRY;
    typedef pinocchio::JointDataRevoluteTpl<Scalar, Options, 2> JointDataRZ;
    typedef pinocchio::JointDataRevoluteUnalignedTpl<Scalar, Options> JointDataRevoluteUnaligned;
    typedef boost::variant<JointModelRX, JointModelRY, JointModelRZ, JointModelRevoluteUnaligned>
      JointModelVariant;
    typedef boost::variant<JointDataRX, JointDataRY, JointDataRZ, JointDataRevoluteUnaligned>
      JointDataVariant;
  };

  typedef pinocchio::ModelTpl<double, 0, RevoluteJoints> Model;
  typedef pinocchio::DataTpl<double, 0, RevoluteJoints> Data;
  typedef RevoluteJoints<double, 0> Joints;

  constexpr int kMax = VG_PLANT_MAX_JOINTS;
  constexpr double kVStick = 1e-12;    // plant._V_STICK
  constexpr double kVEventTol = 1e-11; // plant._V_EVENT_TOL
  constexpr int kEventIter = 12;       // plant._EVENT_ITER
  constexpr int kStickSubsteps = 4;    // plant._STICK_SUBSTEPS
  constexpr double kPi = 3.141592653589793; // math.pi

  using Vec = std::array<double, kMax>;
  using Flags = std::array<bool, kMax>;
  using Mat = std::array<Vec, kMax>;
  using RefV = Eigen::Ref<const Eigen::VectorXd>;

  double sign(double v) // np.sign
  {
    return v > 0.0 ? 1.0 : v < 0.0 ? -1.0 : v;
  }

  void format(char * msg, size_t len, const char * fmt, ...)
  {
    if (msg == nullptr || len == 0)
      return;
    va_list args;
    va_start(args, fmt);
    std::vsnprintf(msg, len, fmt, args);
    va_end(args);
  }

  Eigen::Matrix3d mat3(const double * a) // row-major 3x3
  {
    Eigen::Matrix3d m;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c)
        m(r, c) = a[3 * r + c];
    return m;
  }

  bool finite_all(const double * x, int n)
  {
    for (int i = 0; i < n; ++i)
      if (!std::isfinite(x[i]))
        return false;
    return true;
  }
} // namespace

struct vg_plant
{
  Model model;
  Data data;
  int n = 0;                // 0: not configured (no model yet, or a configuration failed)
  vg_plant_model robot{};   // the numbers the model was built from
  vg_plant_params params{};
  Vec fv{}, fc{}, tau_max{}, resolution{};
  int refine = 1;
  bool coulomb = true;
  bool viscous = true;
  // q, dq, tau_applied (n each, contiguous: the live views of plant_core.h)
  std::array<double, 3 * kMax> live{};
  double t = 0.0;
  // held-at-rest shortcut (PlantCore._held_at): at rest at held_q under held_tau
  bool held = false;
  Vec held_q{}, held_tau{};
  Eigen::VectorXd bq, bv, bt;
  char message[VG_PLANT_MESSAGE_SIZE] = {0};

  double * q_ptr() { return live.data(); }
  double * dq_ptr() { return live.data() + n; }
  double * tau_ptr() { return live.data() + 2 * n; }

  // ------------------------------------------------------------ pinocchio
  // Each algorithm remembers its last arguments and result: the stick-slip path asks
  // again for what it just had (the mode selection's M(q), h(q, q') are the first RK4
  // stage's; every iteration of locate_stop starts from the same state).
  struct Memo
  {
    bool valid = false;
    Vec a{}, b{}, c{};
  };
  Memo aba_memo, crba_memo, nle_memo;
  Vec aba_out{}, nle_out{};
  Mat crba_out{};

  bool same(const Vec & x, const Vec & y) const
  {
    for (int i = 0; i < n; ++i)
      if (!(x[i] == y[i]) || std::signbit(x[i]) != std::signbit(y[i]))
        return false;
    return true;
  }

  void aba(const Vec & q, const Vec & v, const Vec & tau, Vec & out)
  {
    if (aba_memo.valid && same(aba_memo.a, q) && same(aba_memo.b, v) && same(aba_memo.c, tau))
    {
      out = aba_out;
      return;
    }
    for (int i = 0; i < n; ++i)
    {
      bq[i] = q[i];
      bv[i] = v[i];
      bt[i] = tau[i];
    }
    const RefV rq(bq), rv(bv), rt(bt);
    const Eigen::VectorXd & a = pinocchio::aba(model, data, rq, rv, rt);
    for (int i = 0; i < n; ++i)
      out[i] = a[i];
    aba_memo = Memo{true, q, v, tau};
    aba_out = out;
  }

  // M(q) by CRBA (it fills the upper triangle; mirrored here).
  void crba(const Vec & q, Mat & M)
  {
    if (crba_memo.valid && same(crba_memo.a, q))
    {
      M = crba_out;
      return;
    }
    for (int i = 0; i < n; ++i)
      bq[i] = q[i];
    const RefV rq(bq);
    const Eigen::MatrixXd & m = pinocchio::crba(model, data, rq);
    for (int i = 0; i < n; ++i)
      for (int j = i; j < n; ++j)
        M[i][j] = M[j][i] = m(i, j);
    crba_memo = Memo{true, q, Vec{}, Vec{}};
    crba_out = M;
  }

  // h(q, q') = C(q, q') q' + g(q) by RNEA.
  void nle(const Vec & q, const Vec & v, Vec & out)
  {
    if (nle_memo.valid && same(nle_memo.a, q) && same(nle_memo.b, v))
    {
      out = nle_out;
      return;
    }
    for (int i = 0; i < n; ++i)
    {
      bq[i] = q[i];
      bv[i] = v[i];
    }
    const RefV rq(bq), rv(bv);
    const Eigen::VectorXd & h = pinocchio::nonLinearEffects(model, data, rq, rv);
    for (int i = 0; i < n; ++i)
      out[i] = h[i];
    nle_memo = Memo{true, q, v, Vec{}};
    nle_out = out;
  }

  // ------------------------------------------------------------ helpers
  // plant._solve_free: M_FF a_F = rhs_F, a_S = 0 (closed forms for one or two free
  // joints, the only cases with a joint stuck for n <= 3).
  void solve_free(const Mat & M, const Vec & r, const Flags & st, Vec & acc) const
  {
    int free[kMax], nf = 0;
    for (int i = 0; i < n; ++i)
    {
      acc[i] = 0.0;
      if (!st[i])
        free[nf++] = i;
    }
    if (nf == 1)
    {
      const int i = free[0];
      acc[i] = r[i] / M[i][i];
    }
    else if (nf == 2)
    {
      const int i = free[0], j = free[1];
      const double a = M[i][i], c = M[i][j], d = M[j][j];
      const double det = a * d - c * c;
      acc[i] = (d * r[i] - c * r[j]) / det;
      acc[j] = (a * r[j] - c * r[i]) / det;
    }
    // nf == n: no joint stuck; the callers use aba then
  }

  // ------------------------------------------------------------ mode selection
  // PlantCore._select_mode (friction=False): snaps dq in place, gives the stuck
  // flags and the Coulomb directions.
  void select_mode(const Vec & q, Vec & dq, const Vec & tau, Flags & st, Vec & sg)
  {
    bool any = false;
    for (int i = 0; i < n; ++i)
    {
      st[i] = std::fabs(dq[i]) <= kVStick;
      any = any || st[i];
    }
    if (!any)
    {
      for (int i = 0; i < n; ++i)
        sg[i] = sign(dq[i]);
      return;
    }
    Vec kin{};
    for (int i = 0; i < n; ++i)
    {
      if (st[i])
        dq[i] = 0.0;
      sg[i] = sign(dq[i]);
      kin[i] = fc[i] * sg[i];
    }
    Mat M{};
    crba(q, M);
    Vec h{};
    nle(q, dq, h);
    Vec rhs{}; // tau - h - Fv q' (the viscous term vanishes on stuck joints)
    for (int i = 0; i < n; ++i)
      rhs[i] = (tau[i] - h[i]) - fv[i] * dq[i];
    Flags held_joint = st;
    int nheld = 0;
    for (int i = 0; i < n; ++i)
      nheld += held_joint[i];
    while (true)
    {
      bool any_free = false;
      for (int i = 0; i < n; ++i)
        any_free = any_free || !st[i];
      // holding torques f_S = tau_S - h_S - M_SF q''_F  (q''_S = 0)
      Vec hold = rhs;
      if (any_free)
      {
        Vec r{}, acc{};
        for (int i = 0; i < n; ++i)
          r[i] = rhs[i] - kin[i];
        solve_free(M, r, st, acc);
        for (int i = 0; i < n; ++i)
        {
          double m_acc = 0.0;
          for (int j = 0; j < n; ++j)
            m_acc += M[i][j] * acc[j];
          hold[i] = rhs[i] - m_acc;
        }
      }
      int worst = -1;
      double excess = 0.0;
      for (int i = 0; i < n; ++i)
      {
        if (!held_joint[i])
          continue;
        const double e = std::fabs(hold[i]) - fc[i];
        if (e > excess)
        {
          worst = i;
          excess = e;
        }
      }
      if (worst < 0)
        return;
      st[worst] = false;
      held_joint[worst] = false;
      --nheld;
      sg[worst] = hold[worst] > 0.0 ? 1.0 : -1.0;
      kin[worst] = fc[worst] * sg[worst];
      if (nheld == 0)
        return;
    }
  }

  // ------------------------------------------------------------ RK4 in a frozen mode
  // PlantCore._accel_mode.
  void accel(
    const Vec & q, const Vec & v, const Vec & tau, const Vec & kin, const Flags & st,
    bool any_stuck, Vec & a)
  {
    Vec t{};
    for (int i = 0; i < n; ++i)
      t[i] = (tau[i] - fv[i] * v[i]) - kin[i];
    if (!any_stuck)
    {
      aba(q, v, t, a);
      return;
    }
    Mat M{};
    crba(q, M);
    Vec h{};
    nle(q, v, h);
    for (int i = 0; i < n; ++i)
      t[i] = t[i] - h[i];
    solve_free(M, t, st, a);
  }

  // PlantCore._rk4_mode: one RK4 step in the frozen mode; stuck joints stay put.
  void rk4_mode(
    const Vec & q, const Vec & dq, const Vec & tau, double dt, const Flags & st,
    const Vec & kin, Vec & q_new, Vec & dq_new)
  {
    bool any_stuck = false, all_stuck = true;
    for (int i = 0; i < n; ++i)
    {
      any_stuck = any_stuck || st[i];
      all_stuck = all_stuck && st[i];
    }
    if (all_stuck)
    {
      q_new = q;
      dq_new = Vec{};
      return;
    }
    const double half = 0.5 * dt;
    const double s = dt / 6.0;
    Vec a1{}, a2{}, a3{}, a4{}, w2{}, w3{}, w4{}, p{};
    accel(q, dq, tau, kin, st, any_stuck, a1);
    for (int i = 0; i < n; ++i)
    {
      w2[i] = dq[i] + half * a1[i];
      p[i] = q[i] + half * dq[i];
    }
    accel(p, w2, tau, kin, st, any_stuck, a2);
    for (int i = 0; i < n; ++i)
    {
      w3[i] = dq[i] + half * a2[i];
      p[i] = q[i] + half * w2[i];
    }
    accel(p, w3, tau, kin, st, any_stuck, a3);
    for (int i = 0; i < n; ++i)
    {
      w4[i] = dq[i] + dt * a3[i];
      p[i] = q[i] + dt * w3[i];
    }
    accel(p, w4, tau, kin, st, any_stuck, a4);
    for (int i = 0; i < n; ++i)
    {
      if (st[i])
      {
        q_new[i] = q[i];
        dq_new[i] = 0.0;
        continue;
      }
      q_new[i] = q[i] + s * (((dq[i] + 2.0 * w2[i]) + 2.0 * w3[i]) + w4[i]);
      dq_new[i] = dq[i] + s * (((a1[i] + 2.0 * a2[i]) + 2.0 * a3[i]) + a4[i]);
    }
  }

  // PlantCore._rk4_smooth: `count` RK4 steps of q'' = aba(q, q', tau - Fv q').
  void smooth(Vec & q, Vec & v, const Vec & tau, double dt, int count)
  {
    const double half = 0.5 * dt;
    const double s = dt / 6.0;
    Vec a1{}, a2{}, a3{}, a4{}, w2{}, w3{}, w4{}, p{}, t{};
    auto torque = [&](const Vec & vel) {
      for (int i = 0; i < n; ++i)
        t[i] = viscous ? tau[i] - fv[i] * vel[i] : tau[i];
    };
    for (int k = 0; k < count; ++k)
    {
      torque(v);
      aba(q, v, t, a1);
      for (int i = 0; i < n; ++i)
      {
        w2[i] = v[i] + half * a1[i];
        p[i] = q[i] + half * v[i];
      }
      torque(w2);
      aba(p, w2, t, a2);
      for (int i = 0; i < n; ++i)
      {
        w3[i] = v[i] + half * a2[i];
        p[i] = q[i] + half * w2[i];
      }
      torque(w3);
      aba(p, w3, t, a3);
      for (int i = 0; i < n; ++i)
      {
        w4[i] = v[i] + dt * a3[i];
        p[i] = q[i] + dt * w3[i];
      }
      torque(w4);
      aba(p, w4, t, a4);
      for (int i = 0; i < n; ++i)
      {
        q[i] = q[i] + s * (((v[i] + 2.0 * w2[i]) + 2.0 * w3[i]) + w4[i]);
        v[i] = v[i] + s * (((a1[i] + 2.0 * a2[i]) + 2.0 * a3[i]) + a4[i]);
      }
    }
  }

  // ------------------------------------------------------------ stop events
  // np.min of sgn * dq over the moving joints (NaN propagates, as in numpy).
  double min_moving(const Vec & sgn, const Vec & dq, const Flags & moving) const
  {
    double m = std::numeric_limits<double>::infinity();
    bool nan = false;
    for (int i = 0; i < n; ++i)
    {
      if (!moving[i])
        continue;
      const double x = sgn[i] * dq[i];
      if (std::isnan(x))
        nan = true;
      else if (x < m)
        m = x;
    }
    return nan ? std::numeric_limits<double>::quiet_NaN() : m;
  }

  // PlantCore._locate_stop: theta and the state there (stopped velocities 0).
  double locate_stop(
    const Vec & q, const Vec & dq, const Vec & tau, double dt, const Flags & st,
    const Vec & kin, const Vec & sgn, const Flags & moving, const Vec & dq1, Vec & qt,
    Vec & dqt)
  {
    double a = 0.0, fa = min_moving(sgn, dq, moving);
    double b = 1.0, fb = min_moving(sgn, dq1, moving);
    int side = 0;
    double theta = b;
    bool converged = false;
    for (int it = 0; it < kEventIter; ++it)
    {
      theta = b - fb * (b - a) / (fb - fa);
      rk4_mode(q, dq, tau, theta * dt, st, kin, qt, dqt);
      const double ft = min_moving(sgn, dqt, moving);
      if (std::fabs(ft) <= kVEventTol)
      {
        converged = true;
        break;
      }
      if (ft > 0.0)
      {
        a = theta;
        fa = ft;
        if (side == 1)
          fb *= 0.5;
        side = 1;
      }
      else
      {
        b = theta;
        fb = ft;
        if (side == -1)
          fa *= 0.5;
        side = -1;
      }
    }
    if (!converged) // take the bracket end just past the stop
    {
      theta = b;
      rk4_mode(q, dq, tau, theta * dt, st, kin, qt, dqt);
    }
    for (int i = 0; i < n; ++i)
      if (moving[i] && sgn[i] * dqt[i] <= kVEventTol)
        dqt[i] = 0.0;
    return theta;
  }

  // ------------------------------------------------------------ one substep
  // PlantCore._substep_stick_slip: returns whether every joint was held throughout.
  bool substep(Vec & q, Vec & dq, const Vec & tau, double dt)
  {
    double remaining = dt;
    Flags st{}, moving{};
    Vec sg{}, kin{}, q1{}, dq1{};
    for (int iter = 0; iter < 2 * n + 2; ++iter)
    {
      select_mode(q, dq, tau, st, sg);
      bool all_st = true;
      for (int i = 0; i < n; ++i)
        all_st = all_st && st[i];
      if (all_st)
        return remaining == dt;
      for (int i = 0; i < n; ++i)
      {
        moving[i] = dq[i] != 0.0; // free joints already in motion (not just released)
        kin[i] = fc[i] * sg[i];
      }
      rk4_mode(q, dq, tau, remaining, st, kin, q1, dq1);
      bool stop = false;
      for (int i = 0; i < n; ++i)
        stop = stop || (moving[i] && sg[i] * dq1[i] <= 0.0);
      if (!stop)
      {
        // a just-released joint moving against its release direction is stopped
        for (int i = 0; i < n; ++i)
          if (!(st[i] || moving[i]) && sg[i] * dq1[i] <= 0.0)
            dq1[i] = 0.0;
        q = q1;
        dq = dq1;
        return false;
      }
      // a moving joint stops inside the interval: locate the first stop
      Vec qt{}, dqt{};
      const double theta = locate_stop(q, dq, tau, remaining, st, kin, sg, moving, dq1, qt, dqt);
      q = qt;
      dq = dqt;
      remaining *= 1.0 - theta;
      if (remaining <= 0.0)
        return false;
    }
    // Too many events in one substep (pathological): finish without event handling.
    select_mode(q, dq, tau, st, sg);
    for (int i = 0; i < n; ++i)
      kin[i] = fc[i] * sg[i];
    rk4_mode(q, dq, tau, remaining, st, kin, q1, dq1);
    for (int i = 0; i < n; ++i)
      if (!st[i] && sg[i] * dq1[i] < 0.0)
        dq1[i] = 0.0;
    q = q1;
    dq = dq1;
    return false;
  }

  // ------------------------------------------------------------ one step
  // PlantCore._advance_stick_slip.  Sets held/held_q/held_tau in `arm` when every
  // joint was held for a whole substep (committed by the caller).
  void advance(Vec & q, Vec & dq, const Vec & tau, double dt, bool & arm)
  {
    arm = false;
    if (held)
    {
      bool at = true;
      for (int i = 0; i < n; ++i)
        at = at && dq[i] == 0.0 && held_q[i] == q[i] && held_tau[i] == tau[i];
      if (at)
      {
        dq = Vec{};
        return;
      }
    }
    int count = params.substeps;
    int ref = refine;
    const Flags none{};
    while (count > 0)
    {
      // every joint sliding: a plain RK4 substep with the Coulomb signs of the motion,
      // kept unless a joint's velocity reaches zero or reverses within it
      bool sliding = true;
      for (int i = 0; i < n; ++i)
        sliding = sliding && std::fabs(dq[i]) > kVStick;
      if (sliding)
      {
        Vec sg{}, kin{}, q1{}, dq1{};
        for (int i = 0; i < n; ++i)
        {
          sg[i] = sign(dq[i]);
          kin[i] = fc[i] * sg[i];
        }
        rk4_mode(q, dq, tau, dt, none, kin, q1, dq1);
        bool keeps = true;
        for (int i = 0; i < n; ++i)
          keeps = keeps && sg[i] * dq1[i] > 0.0;
        if (keeps)
        {
          q = q1;
          dq = dq1;
          --count;
          continue;
        }
      }
      // a joint is at rest or stops: the rest of the step in substeps of at most
      // h / kStickSubsteps
      if (ref > 1)
      {
        dt = dt / ref;
        count = count * ref;
        ref = 1;
      }
      const bool all_held = substep(q, dq, tau, dt);
      --count;
      if (all_held)
      {
        arm = true;
        return;
      }
    }
  }

  int fail(int code, const char * fmt, ...)
  {
    va_list args;
    va_start(args, fmt);
    std::vsnprintf(message, sizeof message, fmt, args);
    va_end(args);
    return code;
  }

  // PlantCore.step.
  int step(const double * tau_in, double h)
  {
    if (!(h > 0.0 && h < std::numeric_limits<double>::infinity()))
      return fail(VG_PLANT_BAD_ARGUMENT, "h must be finite and > 0; got h=%g", h);
    Vec q{}, dq{}, tau{};
    for (int i = 0; i < n; ++i)
    {
      if (!std::isfinite(tau_in[i]))
        return fail(
          VG_PLANT_BAD_ARGUMENT, "tau[%d] must be finite; got tau[%d]=%g", i + 1, i + 1,
          tau_in[i]);
      tau[i] = tau_in[i];
      q[i] = q_ptr()[i];
      dq[i] = dq_ptr()[i];
    }
    if (params.saturation) // clip to [-tau_max, tau_max]
      for (int i = 0; i < n; ++i)
        tau[i] = std::fmin(std::fmax(tau[i], -tau_max[i]), tau_max[i]);
    const double dt = h / params.substeps;
    bool arm = false;
    if (coulomb)
      advance(q, dq, tau, dt, arm);
    else
      smooth(q, dq, tau, dt, params.substeps);
    for (int i = 0; i < n; ++i)
      if (!std::isfinite(q[i]) || !std::isfinite(dq[i]))
        return fail(
          VG_PLANT_NOT_FINITE,
          "the plant state is not finite after the step from t=%.17g with h=%g: "
          "q[%d]=%g, dq[%d]=%g (tau[%d]=%g); the state is kept at t=%.17g",
          t, h, i + 1, q[i], i + 1, dq[i], i + 1, tau[i], t);
    if (arm)
    {
      held = true;
      held_q = q;
      held_tau = tau;
    }
    for (int i = 0; i < n; ++i)
    {
      q_ptr()[i] = q[i];
      dq_ptr()[i] = dq[i];
      tau_ptr()[i] = tau[i];
    }
    t += h;
    return VG_PLANT_OK;
  }

  void reset()
  {
    for (int i = 0; i < n; ++i)
    {
      q_ptr()[i] = params.q0[i];
      dq_ptr()[i] = params.dq0[i];
      tau_ptr()[i] = 0.0;
    }
    t = 0.0;
    held = false;
    held_q = Vec{}; // as a new plant's: the flat state of a reset plant is a new one's
    held_tau = Vec{};
  }
};

namespace
{
  // The parameter checks of PlantParams, with the FMU variables' names.
  int check(const vg_plant_model * m, const vg_plant_params * p, char * msg, size_t len)
  {
    if (m == nullptr || p == nullptr)
    {
      format(msg, len, "model and params must not be NULL");
      return VG_PLANT_BAD_ARGUMENT;
    }
    const int n = m->n;
    if (n < 1 || n > kMax)
    {
      format(msg, len, "the model must have 1 to %d joints; got n=%d", kMax, n);
      return VG_PLANT_BAD_ARGUMENT;
    }
    for (int j = 0; j < n; ++j)
    {
      if (m->joint_type[j] < VG_PLANT_JOINT_RX || m->joint_type[j] > VG_PLANT_JOINT_REVOLUTE_UNALIGNED)
      {
        format(
          msg, len, "joint_type[%d] must be 0 (RX), 1 (RY), 2 (RZ) or 3 (revolute unaligned); "
          "got joint_type[%d]=%d", j + 1, j + 1, m->joint_type[j]);
        return VG_PLANT_BAD_ARGUMENT;
      }
      if (m->parent[j] < 0 || m->parent[j] > j)
      {
        format(
          msg, len, "parent[%d] must be in [0, %d]; got parent[%d]=%d", j + 1, j, j + 1,
          m->parent[j]);
        return VG_PLANT_BAD_ARGUMENT;
      }
      if (
        !finite_all(m->axis[j], 3) || !finite_all(m->placement[j], 12)
        || !finite_all(m->inertia[j], 13) || !(m->inertia[j][0] >= 0.0)
        || !std::isfinite(m->armature[j]) || !(m->viscous[j] >= 0.0)
        || !(m->coulomb[j] >= 0.0) || !std::isfinite(m->viscous[j] + m->coulomb[j])
        || !(m->tau_max[j] > 0.0) || !std::isfinite(m->tau_max[j]))
      {
        format(msg, len, "the numbers of joint %d of the model are not valid", j + 1);
        return VG_PLANT_BAD_ARGUMENT;
      }
    }
    if (!finite_all(m->gravity, 6) || !finite_all(m->tip, 3) || m->tip_joint < 1 || m->tip_joint > n)
    {
      format(msg, len, "the model's gravity or tip is not valid (tip_joint=%d)", m->tip_joint);
      return VG_PLANT_BAD_ARGUMENT;
    }
    if (p->substeps < 1)
    {
      format(msg, len, "substeps must be an integer in [1, inf]; got substeps=%d", p->substeps);
      return VG_PLANT_BAD_ARGUMENT;
    }
    const struct
    {
      const char * name;
      int value;
    } flags[] = {
      {"friction", p->friction}, {"saturation", p->saturation}, {"quantization", p->quantization}};
    for (const auto & f : flags)
      if (f.value != 0 && f.value != 1)
      {
        format(msg, len, "%s must be 0 or 1 (false or true); got %s=%d", f.name, f.name, f.value);
        return VG_PLANT_BAD_ARGUMENT;
      }
    bool uniform = true;
    for (int j = 1; j < n; ++j)
      uniform = uniform && p->encoder_counts_per_rev[j] == p->encoder_counts_per_rev[0];
    for (int j = 0; j < n; ++j)
    {
      const double c = p->encoder_counts_per_rev[j];
      if (!(c >= 1.0 && c <= 9007199254740992.0 && c == std::floor(c)))
      {
        if (uniform)
          format(
            msg, len, "encoder_counts_per_rev must be an integer in [1, inf]; "
            "got encoder_counts_per_rev=%g", c);
        else
          format(
            msg, len, "encoder_counts_per_rev[%d] must be an integer in [1, inf]; "
            "got encoder_counts_per_rev[%d]=%g", j + 1, j + 1, c);
        return VG_PLANT_BAD_ARGUMENT;
      }
    }
    const struct
    {
      const char * name;
      double value;
    } reals[] = {{"payload", p->payload}, {"friction_scale", p->friction_scale}};
    for (const auto & r : reals)
    {
      if (!std::isfinite(r.value))
      {
        format(msg, len, "%s must be finite; got %s=%g", r.name, r.name, r.value);
        return VG_PLANT_BAD_ARGUMENT;
      }
      if (r.value < 0.0)
      {
        format(msg, len, "%s must be >= 0; got %s=%g", r.name, r.name, r.value);
        return VG_PLANT_BAD_ARGUMENT;
      }
    }
    for (int j = 0; j < n; ++j)
    {
      if (!std::isfinite(p->q0[j]))
      {
        format(msg, len, "q0[%d] must be finite; got q0[%d]=%g", j + 1, j + 1, p->q0[j]);
        return VG_PLANT_BAD_ARGUMENT;
      }
      if (!std::isfinite(p->dq0[j]))
      {
        format(msg, len, "dq0[%d] must be finite; got dq0[%d]=%g", j + 1, j + 1, p->dq0[j]);
        return VG_PLANT_BAD_ARGUMENT;
      }
    }
    format(msg, len, "%s", "");
    return VG_PLANT_OK;
  }

  // The bodies' inertias of pinocchio's model: the robot's, the payload a point mass at
  // the tip (load_robot(payload=...)).  Joint j is pinocchio joint j + 1.
  void set_inertias(const vg_plant_model & m, double payload, Model & model)
  {
    for (int j = 0; j < m.n; ++j)
    {
      const double * in = m.inertia[j];
      model.inertias[static_cast<pinocchio::JointIndex>(j + 1)] = pinocchio::Inertia(
        in[0], Eigen::Vector3d(in[1], in[2], in[3]), pinocchio::Symmetric3(mat3(in + 4)));
    }
    if (payload > 0.0)
    {
      const pinocchio::Inertia point(
        payload, Eigen::Vector3d(m.tip[0], m.tip[1], m.tip[2]), pinocchio::Symmetric3::Zero());
      const auto jid = static_cast<pinocchio::JointIndex>(m.tip_joint);
      model.inertias[jid] = model.inertias[jid] + point;
    }
  }

  // The pinocchio model of a vg_plant_model with the payload at the tip (load_robot).
  void build_model(const vg_plant_model & m, double payload, Model & model)
  {
    for (int j = 0; j < m.n; ++j)
    {
      const double * pl = m.placement[j];
      const pinocchio::SE3 placement(mat3(pl), Eigen::Vector3d(pl[9], pl[10], pl[11]));
      const std::string name = "joint" + std::to_string(j + 1);
      const pinocchio::JointIndex parent = static_cast<pinocchio::JointIndex>(m.parent[j]);
      switch (m.joint_type[j])
      {
      case VG_PLANT_JOINT_RX:
        model.addJoint(parent, Joints::JointModelRX(), placement, name);
        break;
      case VG_PLANT_JOINT_RY:
        model.addJoint(parent, Joints::JointModelRY(), placement, name);
        break;
      case VG_PLANT_JOINT_RZ:
        model.addJoint(parent, Joints::JointModelRZ(), placement, name);
        break;
      default:
        model.addJoint(
          parent, Joints::JointModelRevoluteUnaligned(m.axis[j][0], m.axis[j][1], m.axis[j][2]),
          placement, name);
      }
    }
    for (int j = 0; j < m.n; ++j)
      model.armature[j] = m.armature[j];
    model.gravity = pinocchio::Motion(
      Eigen::Vector3d(m.gravity[0], m.gravity[1], m.gravity[2]),
      Eigen::Vector3d(m.gravity[3], m.gravity[4], m.gravity[5]));
    set_inertias(m, payload, model);
  }

  // vg_plant_configure after vg_plant_check.  pinocchio's model and data are built
  // only for another robot than the plant's; for the same one the parameters change
  // nothing of the model but the inertias (the payload), which are set in place.
  int configure(vg_plant & plant, const vg_plant_model & m, const vg_plant_params & p, char * msg,
                size_t len)
  {
    const int n = m.n;
    if (plant.n == 0 || std::memcmp(&plant.robot, &m, sizeof m) != 0)
    {
      Model model;
      build_model(m, p.payload, model);
      if (model.nv != n || model.nq != n)
      {
        format(msg, len, "the model must have %d one-DOF joints; got nq=%d, nv=%d", n,
               static_cast<int>(model.nq), static_cast<int>(model.nv));
        return VG_PLANT_BAD_ARGUMENT;
      }
      plant.n = 0; // a failure from here on leaves a plant that configure builds again
      plant.model = std::move(model);
      plant.data = Data(plant.model);
      plant.bq = Eigen::VectorXd::Zero(n);
      plant.bv = Eigen::VectorXd::Zero(n);
      plant.bt = Eigen::VectorXd::Zero(n);
      plant.robot = m;
    }
    else
      set_inertias(m, p.payload, plant.model);
    plant.aba_memo.valid = plant.crba_memo.valid = plant.nle_memo.valid = false;
    plant.n = n;
    plant.params = p;
    bool any_fc = false, any_fv = false;
    for (int i = 0; i < n; ++i)
    {
      // load_robot(friction_scale=...) then PlantCore (friction off: zeros)
      plant.fv[i] = p.friction ? m.viscous[i] * p.friction_scale : 0.0;
      plant.fc[i] = p.friction ? m.coulomb[i] * p.friction_scale : 0.0;
      plant.tau_max[i] = m.tau_max[i];
      plant.resolution[i] = 2.0 * kPi / p.encoder_counts_per_rev[i];
      any_fc = any_fc || plant.fc[i] > 0.0;
      any_fv = any_fv || plant.fv[i] > 0.0;
    }
    plant.coulomb = p.friction && any_fc;
    plant.viscous = p.friction && any_fv;
    plant.refine = (kStickSubsteps + p.substeps - 1) / p.substeps;
    plant.message[0] = '\0';
    plant.reset();
    return VG_PLANT_OK;
  }
} // namespace

extern "C" {

VG_PLANT_API void vg_plant_default_params(vg_plant_params * p)
{
  *p = vg_plant_params{};
  p->substeps = 1;
  p->friction = 1;
  p->saturation = 1;
  p->quantization = 0;
  for (int j = 0; j < kMax; ++j)
    p->encoder_counts_per_rev[j] = 1024000.0; // plant.DEFAULT_ENCODER_COUNTS
  p->payload = 0.0;
  p->friction_scale = 1.0;
}

VG_PLANT_API int vg_plant_check(
  const vg_plant_model * model, const vg_plant_params * params, char * msg, size_t len)
{
  return check(model, params, msg, len);
}

VG_PLANT_API vg_plant * vg_plant_create(
  const vg_plant_model * m, const vg_plant_params * p, char * msg, size_t len)
{
  if (check(m, p, msg, len) != VG_PLANT_OK)
    return nullptr;
  vg_plant * plant = nullptr;
  try
  {
    plant = new vg_plant();
    if (configure(*plant, *m, *p, msg, len) == VG_PLANT_OK)
      return plant;
  }
  catch (const std::exception & e)
  {
    format(msg, len, "cannot create the plant: %s", e.what());
  }
  catch (...)
  {
    format(msg, len, "cannot create the plant: unknown C++ exception");
  }
  delete plant;
  return nullptr;
}

VG_PLANT_API int vg_plant_configure(
  vg_plant * plant, const vg_plant_model * m, const vg_plant_params * p, char * msg, size_t len)
{
  if (plant == nullptr)
  {
    format(msg, len, "plant must not be NULL");
    return VG_PLANT_BAD_ARGUMENT;
  }
  const int status = check(m, p, msg, len);
  if (status != VG_PLANT_OK)
    return status;
  try
  {
    return configure(*plant, *m, *p, msg, len);
  }
  catch (const std::exception & e)
  {
    format(msg, len, "cannot configure the plant: %s", e.what());
  }
  catch (...)
  {
    format(msg, len, "cannot configure the plant: unknown C++ exception");
  }
  plant->n = 0;
  return VG_PLANT_FAILED;
}

VG_PLANT_API void vg_plant_free(vg_plant * plant)
{
  delete plant;
}

VG_PLANT_API void vg_plant_reset(vg_plant * plant)
{
  if (plant != nullptr)
    plant->reset();
}

VG_PLANT_API int vg_plant_n(const vg_plant * plant)
{
  return plant == nullptr ? 0 : plant->n;
}

VG_PLANT_API int vg_plant_step(vg_plant * plant, const double * tau, double h)
{
  if (plant == nullptr)
    return VG_PLANT_BAD_ARGUMENT;
  if (tau == nullptr)
    return plant->fail(VG_PLANT_BAD_ARGUMENT, "tau must not be NULL");
  try
  {
    return plant->step(tau, h);
  }
  catch (const std::exception & e)
  {
    return plant->fail(VG_PLANT_FAILED, "plant step failed: %s", e.what());
  }
  catch (...)
  {
    return plant->fail(VG_PLANT_FAILED, "plant step failed: unknown C++ exception");
  }
}

VG_PLANT_API const char * vg_plant_message(const vg_plant * plant)
{
  return plant == nullptr ? "no plant (NULL)" : plant->message;
}

VG_PLANT_API const double * vg_plant_q(const vg_plant * plant)
{
  return plant->live.data();
}

VG_PLANT_API const double * vg_plant_dq(const vg_plant * plant)
{
  return plant->live.data() + plant->n;
}

VG_PLANT_API const double * vg_plant_tau_applied(const vg_plant * plant)
{
  return plant->live.data() + 2 * plant->n;
}

VG_PLANT_API double vg_plant_time(const vg_plant * plant)
{
  return plant->t;
}

VG_PLANT_API void vg_plant_q_measured(const vg_plant * plant, double * out)
{
  const double * q = plant->live.data();
  for (int i = 0; i < plant->n; ++i)
  {
    if (!plant->params.quantization)
      out[i] = q[i];
    else // np.round: to the nearest count, ties to even
      out[i] = std::nearbyint(q[i] / plant->resolution[i]) * plant->resolution[i];
  }
}

VG_PLANT_API int vg_plant_set_joint_state(vg_plant * plant, const double * q, const double * dq)
{
  if (plant == nullptr)
    return VG_PLANT_BAD_ARGUMENT;
  if (q == nullptr || dq == nullptr)
    return plant->fail(VG_PLANT_BAD_ARGUMENT, "q and dq must not be NULL");
  const int n = plant->n;
  for (int i = 0; i < n; ++i)
  {
    if (!std::isfinite(q[i]))
      return plant->fail(
        VG_PLANT_BAD_ARGUMENT, "q[%d] must be finite; got q[%d]=%g", i + 1, i + 1, q[i]);
    if (!std::isfinite(dq[i]))
      return plant->fail(
        VG_PLANT_BAD_ARGUMENT, "dq[%d] must be finite; got dq[%d]=%g", i + 1, i + 1, dq[i]);
  }
  for (int i = 0; i < n; ++i)
  {
    plant->q_ptr()[i] = q[i];
    plant->dq_ptr()[i] = dq[i];
  }
  return VG_PLANT_OK;
}

VG_PLANT_API size_t vg_plant_state_size(const vg_plant * plant)
{
  return static_cast<size_t>(4 + 5 * plant->n);
}

VG_PLANT_API void vg_plant_get_state(const vg_plant * plant, double * out)
{
  const int n = plant->n;
  out[0] = VG_PLANT_API_VERSION;
  out[1] = n;
  out[2] = plant->t;
  for (int i = 0; i < 3 * n; ++i)
    out[3 + i] = plant->live[i];
  out[3 + 3 * n] = plant->held ? 1.0 : 0.0;
  for (int i = 0; i < n; ++i)
  {
    out[4 + 3 * n + i] = plant->held_q[i];
    out[4 + 4 * n + i] = plant->held_tau[i];
  }
}

VG_PLANT_API int vg_plant_set_state(vg_plant * plant, const double * in, size_t size)
{
  if (plant == nullptr)
    return VG_PLANT_BAD_ARGUMENT;
  const int n = plant->n;
  const size_t want = vg_plant_state_size(plant);
  if (in == nullptr || size != want)
    return plant->fail(
      VG_PLANT_BAD_ARGUMENT, "a plant state has %zu values; got %zu", want,
      in == nullptr ? static_cast<size_t>(0) : size);
  if (in[0] != VG_PLANT_API_VERSION || in[1] != n)
    return plant->fail(
      VG_PLANT_BAD_ARGUMENT,
      "the state is not one of this plant (version %d, %d joints); got version=%g, n=%g",
      VG_PLANT_API_VERSION, n, in[0], in[1]);
  if (!finite_all(in, static_cast<int>(size)))
    return plant->fail(VG_PLANT_BAD_ARGUMENT, "the state has a non-finite entry");
  if (in[3 + 3 * n] != 0.0 && in[3 + 3 * n] != 1.0)
    return plant->fail(
      VG_PLANT_BAD_ARGUMENT, "the state's held flag must be 0 or 1; got %g", in[3 + 3 * n]);
  plant->t = in[2];
  for (int i = 0; i < 3 * n; ++i)
    plant->live[i] = in[3 + i];
  plant->held = in[3 + 3 * n] == 1.0;
  for (int i = 0; i < n; ++i)
  {
    plant->held_q[i] = in[4 + 3 * n + i];
    plant->held_tau[i] = in[4 + 4 * n + i];
  }
  return VG_PLANT_OK;
}

VG_PLANT_API size_t vg_plant_model_size(void)
{
  return sizeof(vg_plant_model);
}

VG_PLANT_API size_t vg_plant_params_size(void)
{
  return sizeof(vg_plant_params);
}

VG_PLANT_API void vg_plant_aba(
  vg_plant * plant, const double * q, const double * v, const double * tau, double * out)
{
  Vec a{}, b{}, c{}, r{};
  for (int i = 0; i < plant->n; ++i)
  {
    a[i] = q[i];
    b[i] = v[i];
    c[i] = tau[i];
  }
  plant->aba(a, b, c, r);
  for (int i = 0; i < plant->n; ++i)
    out[i] = r[i];
}

VG_PLANT_API void vg_plant_crba(vg_plant * plant, const double * q, double * out)
{
  Vec a{};
  Mat M{};
  for (int i = 0; i < plant->n; ++i)
    a[i] = q[i];
  plant->crba(a, M);
  for (int i = 0; i < plant->n; ++i)
    for (int j = 0; j < plant->n; ++j)
      out[plant->n * i + j] = M[i][j];
}

VG_PLANT_API void vg_plant_nle(vg_plant * plant, const double * q, const double * v, double * out)
{
  Vec a{}, b{}, r{};
  for (int i = 0; i < plant->n; ++i)
  {
    a[i] = q[i];
    b[i] = v[i];
  }
  plant->nle(a, b, r);
  for (int i = 0; i < plant->n; ++i)
    out[i] = r[i];
}

} // extern "C"
