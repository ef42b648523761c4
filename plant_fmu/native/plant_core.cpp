// Compiled plant core: one call per PlantCore.step (plant_fmu/plant.py).
//
// This is an accelerator of the Python path, which stays the readable reference and the
// test oracle (tests/plant_fmu/test_native_core.py).  Every function below mirrors one
// Python function operation for operation and in the same order, so that with IEEE
// double arithmetic (no -ffast-math, no FMA contraction: see
// plant_fmu/native_core.py for the compiler flags) the results are bit-identical:
//
//   step              PlantCore.step / _step_floats (saturation clip)
//   smooth_kernel     rk4_kernel.moving_kernel(coulomb=False)   (no Coulomb friction)
//   advance           PlantCore._advance_stick_slip
//   moving_kernel     rk4_kernel.moving_kernel                 (all joints sliding)
//   substep           PlantCore._substep_stick_slip
//   select_mode       PlantCore._select_mode_floats (also _select_mode(friction=False))
//   rk4_mode          PlantCore._rk4_mode (mode_kernel / _rk4_mode_reference)
//   locate_stop       PlantCore._locate_stop
//
// The rigid-body dynamics are pinocchio's (aba, crba, nonLinearEffects), compiled here
// from pinocchio's headers (header-only: no link to libpinocchio_default, no ABI
// coupling with the wheel; the model is rebuilt joint by joint from the Python
// pinocchio.Model's own numbers, see plant_fmu/native_core.py).
//
// One place is not plain scalar arithmetic in Python: the holding torques of the mode
// selection use numpy's ``M @ a`` (BLAS dgemv).  ``mat_vec`` reproduces the operation
// order that numpy's OpenBLAS kernel uses for 2x2 and 3x3 C-ordered matrices on x86-64
// with FMA (measured; see native_core.py).  Those torques only enter comparisons
// (release decisions), never the state.

#include <array>
#include <cmath>
#include <cstring>
#include <exception>
#include <limits>
#include <string>

#include <Eigen/Core>

#include "pinocchio/algorithm/aba.hpp"
#include "pinocchio/algorithm/crba.hpp"
#include "pinocchio/algorithm/rnea.hpp"
#include "pinocchio/multibody.hpp"

namespace
{
  constexpr int kMax = 3;                 // the stick-slip closed forms cover n <= 3
  constexpr double kVStick = 1e-12;       // plant._V_STICK
  constexpr double kVEventTol = 1e-11;    // plant._V_EVENT_TOL
  constexpr int kEventIter = 12;          // plant._EVENT_ITER

  using Vec = std::array<double, kMax>;
  using Flags = std::array<bool, kMax>;
  using Mat = std::array<Vec, kMax>;
  using RefV = Eigen::Ref<const Eigen::VectorXd>;

  // Return codes of vg_plant_step.
  constexpr int kOk = 0;
  constexpr int kNonFinite = 1;  // a torque entry is not finite: nothing changed
  constexpr int kNoFreeJoint = 2;  // mode_kernel would raise ValueError (all joints stuck)
  constexpr int kException = 3;  // pinocchio threw

  struct NoFreeJoint
  {
  };

  struct Plant
  {
    pinocchio::Model model;
    pinocchio::Data data;
    int n = 0;
    Vec fv{}, fc{}, tau_max{};
    int substeps = 1;
    int refine = 1;
    bool saturation = true;
    bool coulomb = true;
    bool viscous = true;
    bool held_valid = false;
    Vec held_q{}, held_tau{};
    double * io = nullptr;  // q, dq, tau in; q, dq, tau_applied out (6 n doubles)
    Eigen::VectorXd bq, bv, bt;
    std::string error;

    // ------------------------------------------------------------ pinocchio
    // Each algorithm remembers its last arguments and result: the stick-slip path
    // asks again for what it just had (the mode selection's M(q), h(q, q') are the
    // first RK4 stage's; every iteration of locate_stop starts from the same state).
    // A hit needs bit-identical arguments (memcmp), so it returns exactly what the
    // call would: these are pure functions of their arguments for a fixed model.
    struct Memo
    {
      bool valid = false;
      Vec a{}, b{}, c{};
    };
    Memo aba_memo, crba_memo, nle_memo;
    Vec aba_out{}, nle_out{};
    Mat crba_out{};
    long calls[3] = {0, 0, 0}, hits[3] = {0, 0, 0};  // aba, crba, nle (diagnostics)

    bool same(const Vec & x, const Vec & y) const
    {
      return std::memcmp(x.data(), y.data(), sizeof(double) * n) == 0;
    }

    void aba(const Vec & q, const Vec & v, const Vec & tau, Vec & out)
    {
      ++calls[0];
      if (aba_memo.valid && same(aba_memo.a, q) && same(aba_memo.b, v) && same(aba_memo.c, tau))
      {
        ++hits[0];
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

    // M(q) by CRBA; only the upper triangle is read (CRBA fills it; the binding mirrors).
    void crba(const Vec & q, Mat & M)
    {
      ++calls[1];
      if (crba_memo.valid && same(crba_memo.a, q))
      {
        ++hits[1];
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

    void nle(const Vec & q, const Vec & v, Vec & out)
    {
      ++calls[2];
      if (nle_memo.valid && same(nle_memo.a, q) && same(nle_memo.b, v))
      {
        ++hits[2];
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
    static double sign(double v)  // np.sign
    {
      return v > 0.0 ? 1.0 : v < 0.0 ? -1.0 : v;
    }

    // numpy ``M @ x`` for C-ordered n x n float64 (OpenBLAS dgemv, x86-64 FMA kernel).
    void mat_vec(const Mat & M, const Vec & x, Vec & y) const
    {
      for (int i = 0; i < n; ++i)
      {
        if (n == 1)
          y[i] = M[i][0] * x[0];
        else if (n == 2)
          y[i] = std::fma(M[i][0], x[0], M[i][1] * x[1]);
        else
          y[i] = std::fma(M[i][2], x[2], std::fma(M[i][0], x[0], M[i][1] * x[1]));
      }
    }

    // plant._solve_free: M_FF a_F = rhs_F, a_S = 0 (one or two free joints).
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
      else
        throw NoFreeJoint();  // not reached for n <= 3 with a joint stuck
    }

    // ------------------------------------------------------------ mode selection
    // PlantCore._select_mode_floats: dq snapped in place; stuck flags and directions.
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
      for (int i = 0; i < n; ++i)
        if (st[i])
          dq[i] = 0.0;
      Vec kin{};
      for (int i = 0; i < n; ++i)
      {
        sg[i] = sign(dq[i]);
        kin[i] = fc[i] * sg[i];
      }
      Mat M{};
      crba(q, M);
      Vec h{};
      nle(q, dq, h);
      Vec rhs{};
      for (int i = 0; i < n; ++i)
        rhs[i] = (tau[i] - h[i]) - fv[i] * dq[i];
      Flags held = st;  // held joints, in index order
      int nheld = 0;
      for (int i = 0; i < n; ++i)
        nheld += held[i];
      while (true)
      {
        bool any_free = false;
        for (int i = 0; i < n; ++i)
          any_free = any_free || !st[i];
        Vec hold{};
        if (any_free)
        {
          Vec r{}, acc{}, m_acc{};
          for (int i = 0; i < n; ++i)
            r[i] = rhs[i] - kin[i];
          solve_free(M, r, st, acc);
          mat_vec(M, acc, m_acc);
          for (int i = 0; i < n; ++i)
            hold[i] = rhs[i] - m_acc[i];
        }
        else
          hold = rhs;
        int worst = -1;
        double excess = 0.0;
        for (int i = 0; i < n; ++i)
        {
          if (!held[i])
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
        held[worst] = false;
        --nheld;
        sg[worst] = hold[worst] > 0.0 ? 1.0 : -1.0;
        kin[worst] = fc[worst] * sg[worst];
        if (nheld == 0)
          return;
      }
    }

    // ------------------------------------------------------------ RK4 in a frozen mode
    // Accelerations of PlantCore._accel_mode / the stage of rk4_kernel.mode_kernel.
    void accel(
      const Vec & q, const Vec & v, const Vec & tau, const Vec & kin, const Flags & st,
      bool any_stuck, Vec & a)
    {
      if (!any_stuck)
      {
        Vec t{};
        for (int i = 0; i < n; ++i)
          t[i] = (tau[i] - fv[i] * v[i]) - kin[i];
        aba(q, v, t, a);
        return;
      }
      Mat M{};
      crba(q, M);
      Vec h{}, r{};
      nle(q, v, h);
      for (int i = 0; i < n; ++i)
        r[i] = ((tau[i] - fv[i] * v[i]) - kin[i]) - h[i];
      solve_free(M, r, st, a);
    }

    // PlantCore._rk4_mode: one RK4 step in the frozen mode; stuck joints stay put.
    void rk4_mode(
      const Vec & q, const Vec & dq, const Vec & tau, double dt, const Flags & st,
      const Vec & kin, Vec & q_new, Vec & dq_new)
    {
      bool any_stuck = false, any_free = false;
      for (int i = 0; i < n; ++i)
      {
        any_stuck = any_stuck || st[i];
        any_free = any_free || !st[i];
      }
      if (any_stuck && !any_free)
        throw NoFreeJoint();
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
        if (any_stuck && st[i])
        {
          q_new[i] = q[i];
          dq_new[i] = 0.0;
          continue;
        }
        q_new[i] = q[i] + s * (((dq[i] + 2.0 * w2[i]) + 2.0 * w3[i]) + w4[i]);
        dq_new[i] = dq[i] + s * (((a1[i] + 2.0 * a2[i]) + 2.0 * a3[i]) + a4[i]);
      }
    }

    // ------------------------------------------------------------ unrolled kernels
    // rk4_kernel.moving_kernel (coulomb=True): substeps while every joint slides.
    int moving_kernel(Vec & q, Vec & v, const Vec & tau, double dt, int count)
    {
      const double half = 0.5 * dt;
      const double s = dt / 6.0;
      int done = 0;
      Vec k{}, a1{}, a2{}, a3{}, a4{}, w2{}, w3{}, w4{}, p{}, t{}, nv{};
      while (done < count)
      {
        for (int i = 0; i < n; ++i)
          if (std::fabs(v[i]) <= kVStick)
            return done;
        for (int i = 0; i < n; ++i)
          k[i] = v[i] > 0.0 ? fc[i] : -fc[i];
        for (int i = 0; i < n; ++i)
          t[i] = (tau[i] - fv[i] * v[i]) - k[i];
        aba(q, v, t, a1);
        for (int i = 0; i < n; ++i)
        {
          w2[i] = v[i] + half * a1[i];
          p[i] = q[i] + half * v[i];
          t[i] = (tau[i] - fv[i] * w2[i]) - k[i];
        }
        aba(p, w2, t, a2);
        for (int i = 0; i < n; ++i)
        {
          w3[i] = v[i] + half * a2[i];
          p[i] = q[i] + half * w2[i];
          t[i] = (tau[i] - fv[i] * w3[i]) - k[i];
        }
        aba(p, w3, t, a3);
        for (int i = 0; i < n; ++i)
        {
          w4[i] = v[i] + dt * a3[i];
          p[i] = q[i] + dt * w3[i];
          t[i] = (tau[i] - fv[i] * w4[i]) - k[i];
        }
        aba(p, w4, t, a4);
        for (int i = 0; i < n; ++i)
          nv[i] = v[i] + s * (((a1[i] + 2.0 * a2[i]) + 2.0 * a3[i]) + a4[i]);
        for (int i = 0; i < n; ++i)
          if ((k[i] > 0.0 ? nv[i] : -nv[i]) <= 0.0)
            return done;
        for (int i = 0; i < n; ++i)
          q[i] = q[i] + s * (((v[i] + 2.0 * w2[i]) + 2.0 * w3[i]) + w4[i]);
        v = nv;
        ++done;
      }
      return done;
    }

    // rk4_kernel.moving_kernel (coulomb=False): PlantCore._rk4_smooth, `count` substeps.
    void smooth_kernel(Vec & q, Vec & v, const Vec & tau, double dt, int count)
    {
      const double half = 0.5 * dt;
      const double s = dt / 6.0;
      Vec a1{}, a2{}, a3{}, a4{}, w2{}, w3{}, w4{}, p{}, t{}, nv{};
      auto torque = [&](const Vec & vel) {
        for (int i = 0; i < n; ++i)
          t[i] = viscous ? tau[i] - fv[i] * vel[i] : tau[i];
      };
      for (int done = 0; done < count; ++done)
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
          nv[i] = v[i] + s * (((a1[i] + 2.0 * a2[i]) + 2.0 * a3[i]) + a4[i]);
        for (int i = 0; i < n; ++i)
          q[i] = q[i] + s * (((v[i] + 2.0 * w2[i]) + 2.0 * w3[i]) + w4[i]);
        v = nv;
      }
    }

    // ------------------------------------------------------------ stop events
    // np.min over the moving joints (NaN propagates, as in numpy).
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

    // PlantCore._locate_stop: returns theta, the state there (stopped velocities 0).
    double locate_stop(
      const Vec & q, const Vec & dq, const Vec & tau, double dt, const Flags & st,
      const Vec & kin, const Vec & sgn, const Flags & moving, const Vec & phi1, Vec & qt,
      Vec & dqt)
    {
      double a = 0.0, fa = min_moving(sgn, dq, moving);
      double b = 1.0;
      double fb;
      {
        Vec one{};
        one.fill(1.0);
        fb = min_moving(one, phi1, moving);
      }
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
      if (!converged)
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
      Vec sg{}, kin{}, q1{}, dq1{}, phi1{};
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
          moving[i] = dq[i] != 0.0;
          kin[i] = fc[i] * sg[i];
        }
        rk4_mode(q, dq, tau, remaining, st, kin, q1, dq1);
        bool stop = false;
        for (int i = 0; i < n; ++i)
        {
          phi1[i] = sg[i] * dq1[i];
          stop = stop || (moving[i] && phi1[i] <= 0.0);
        }
        if (!stop)
        {
          // a just-released joint moving against its release direction is stopped
          for (int i = 0; i < n; ++i)
            if (!(st[i] || moving[i]) && phi1[i] <= 0.0)
              dq1[i] = 0.0;
          q = q1;
          dq = dq1;
          return false;
        }
        Vec qt{}, dqt{};
        const double theta =
          locate_stop(q, dq, tau, remaining, st, kin, sg, moving, phi1, qt, dqt);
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
    // PlantCore._advance_stick_slip.
    void advance(Vec & q, Vec & dq, const Vec & tau, double dt)
    {
      int count = substeps;
      int ref = refine;
      if (held_valid)
      {
        bool same = true;
        for (int i = 0; i < n; ++i)
          same = same && dq[i] == 0.0 && held_q[i] == q[i] && held_tau[i] == tau[i];
        if (same)
        {
          for (int i = 0; i < n; ++i)
            dq[i] = 0.0;
          return;
        }
      }
      while (true)
      {
        count -= moving_kernel(q, dq, tau, dt, count);
        if (count == 0)
          return;
        if (ref > 1)
        {
          dt = dt / ref;
          count = count * ref;
          ref = 1;
        }
        const bool held = substep(q, dq, tau, dt);
        count -= 1;
        if (held)
        {
          held_valid = true;
          held_q = q;
          held_tau = tau;
          return;
        }
        if (count == 0)
          return;
      }
    }

    // PlantCore.step on the io buffer.
    int step(double h)
    {
      Vec q{}, dq{}, tau{};
      for (int i = 0; i < n; ++i)
      {
        q[i] = io[i];
        dq[i] = io[n + i];
        tau[i] = io[2 * n + i];
        if (!std::isfinite(tau[i]))
          return kNonFinite;
      }
      if (saturation)
        for (int i = 0; i < n; ++i)
        {
          const double hi = tau_max[i], lo = -hi;
          double x = tau[i];
          x = x >= lo ? x : lo;  // np.maximum(tau, -tau_max)
          tau[i] = x <= hi ? x : hi;  // np.minimum(., tau_max)
        }
      const double dt = h / substeps;
      if (!coulomb)
        smooth_kernel(q, dq, tau, dt, substeps);
      else
        advance(q, dq, tau, dt);
      for (int i = 0; i < n; ++i)
      {
        io[3 * n + i] = q[i];
        io[4 * n + i] = dq[i];
        io[5 * n + i] = tau[i];
      }
      return kOk;
    }
  };

  Eigen::Matrix3d mat3(const double * a)  // row-major 3x3
  {
    Eigen::Matrix3d m;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c)
        m(r, c) = a[3 * r + c];
    return m;
  }
} // namespace

extern "C" {

#define VG_API __attribute__((visibility("default")))

/// Build a plant core.  Joint j (0-based, pinocchio joint j + 1) has type
/// ``types[j]`` (0/1/2: revolute about x/y/z, 3: revolute about ``axes[3j:3j+3]``),
/// parent ``parents[j]`` (pinocchio joint index), placement ``placements[12j:]``
/// (rotation row-major, then translation) and inertia ``inertias[13j:]`` (mass, lever,
/// 3x3 rotational inertia about the centre of mass, row-major).  ``gravity`` is the
/// model's gravity (linear, angular).  ``io`` is a caller-owned buffer of 6 n doubles.
/// Returns NULL on failure (unsupported size or joint type).
VG_API void * vg_plant_new(
  int n, const int * types, const int * parents, const double * axes,
  const double * placements, const double * inertias, const double * armature,
  const double * gravity, const double * fv, const double * fc, const double * tau_max,
  int substeps, int refine, int saturation, int coulomb, int viscous, double * io)
{
  if (n < 1 || n > kMax || substeps < 1 || refine < 1 || io == nullptr)
    return nullptr;
  try
  {
    Plant * p = new Plant();
    p->n = n;
    for (int j = 0; j < n; ++j)
    {
      const double * pl = placements + 12 * j;
      const pinocchio::SE3 placement(mat3(pl), Eigen::Vector3d(pl[9], pl[10], pl[11]));
      const std::string name = "joint" + std::to_string(j + 1);
      pinocchio::JointIndex id;
      switch (types[j])
      {
      case 0:
        id = p->model.addJoint(parents[j], pinocchio::JointModelRX(), placement, name);
        break;
      case 1:
        id = p->model.addJoint(parents[j], pinocchio::JointModelRY(), placement, name);
        break;
      case 2:
        id = p->model.addJoint(parents[j], pinocchio::JointModelRZ(), placement, name);
        break;
      case 3:
        id = p->model.addJoint(
          parents[j],
          pinocchio::JointModelRevoluteUnaligned(axes[3 * j], axes[3 * j + 1], axes[3 * j + 2]),
          placement, name);
        break;
      default:
        delete p;
        return nullptr;
      }
      const double * in = inertias + 13 * j;
      p->model.inertias[id] = pinocchio::Inertia(
        in[0], Eigen::Vector3d(in[1], in[2], in[3]), pinocchio::Symmetric3(mat3(in + 4)));
    }
    if (p->model.nv != n || p->model.nq != n)
    {
      delete p;
      return nullptr;
    }
    for (int i = 0; i < n; ++i)
    {
      p->model.armature[i] = armature[i];
      p->fv[i] = fv[i];
      p->fc[i] = fc[i];
      p->tau_max[i] = tau_max[i];
    }
    p->model.gravity = pinocchio::Motion(
      Eigen::Vector3d(gravity[0], gravity[1], gravity[2]),
      Eigen::Vector3d(gravity[3], gravity[4], gravity[5]));
    p->data = pinocchio::Data(p->model);
    p->bq = Eigen::VectorXd::Zero(n);
    p->bv = Eigen::VectorXd::Zero(n);
    p->bt = Eigen::VectorXd::Zero(n);
    p->substeps = substeps;
    p->refine = refine;
    p->saturation = saturation != 0;
    p->coulomb = coulomb != 0;
    p->viscous = viscous != 0;
    p->io = io;
    return p;
  }
  catch (...)
  {
    return nullptr;
  }
}

VG_API void vg_plant_free(void * handle)
{
  delete static_cast<Plant *>(handle);
}

/// Forget the "held at" shortcut (PlantCore.reset).
VG_API void vg_plant_reset(void * handle)
{
  static_cast<Plant *>(handle)->held_valid = false;
}

/// One PlantCore.step of length h on the io buffer; 0 on success (see the codes above).
VG_API int vg_plant_step(void * handle, double h)
{
  Plant * p = static_cast<Plant *>(handle);
  try
  {
    return p->step(h);
  }
  catch (const NoFreeJoint &)
  {
    return kNoFreeJoint;
  }
  catch (const std::exception & e)
  {
    p->error = e.what();
    return kException;
  }
  catch (...)
  {
    p->error = "unknown C++ exception";
    return kException;
  }
}

VG_API const char * vg_plant_error(void * handle)
{
  return static_cast<Plant *>(handle)->error.c_str();
}

// ---- test hooks: pinocchio's algorithms on this core's model -------------------------

/// ``out = aba(q, v, tau)`` (n doubles each).
VG_API void vg_plant_aba(
  void * handle, const double * q, const double * v, const double * tau, double * out)
{
  Plant * p = static_cast<Plant *>(handle);
  Vec a{}, b{}, c{}, r{};
  for (int i = 0; i < p->n; ++i)
  {
    a[i] = q[i];
    b[i] = v[i];
    c[i] = tau[i];
  }
  p->aba(a, b, c, r);
  for (int i = 0; i < p->n; ++i)
    out[i] = r[i];
}

/// ``out = crba(q)`` as a row-major n x n matrix (upper triangle mirrored).
VG_API void vg_plant_crba(void * handle, const double * q, double * out)
{
  Plant * p = static_cast<Plant *>(handle);
  Vec a{};
  Mat M{};
  for (int i = 0; i < p->n; ++i)
    a[i] = q[i];
  p->crba(a, M);
  for (int i = 0; i < p->n; ++i)
    for (int j = 0; j < p->n; ++j)
      out[p->n * i + j] = M[i][j];
}

/// Diagnostics: calls and memo hits of aba, crba, nle since construction (6 longs).
VG_API void vg_plant_counts(void * handle, long * out)
{
  const Plant * p = static_cast<Plant *>(handle);
  for (int k = 0; k < 3; ++k)
  {
    out[k] = p->calls[k];
    out[3 + k] = p->hits[k];
  }
}

/// ``out = nonLinearEffects(q, v)``.
VG_API void vg_plant_nle(void * handle, const double * q, const double * v, double * out)
{
  Plant * p = static_cast<Plant *>(handle);
  Vec a{}, b{}, r{};
  for (int i = 0; i < p->n; ++i)
  {
    a[i] = q[i];
    b[i] = v[i];
  }
  p->nle(a, b, r);
  for (int i = 0; i < p->n; ++i)
    out[i] = r[i];
}

} // extern "C"
