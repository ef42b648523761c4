"""Self-organizing fuzzy PD (SOF-PD) tracking controller.

F. Salas, M. Llama, V. Santibáñez, "A stable self-organizing fuzzy PD control for
robot manipulators", IJICIC 9(5), 2013 (seed 000).  Control law eq. (3)::

    tau = K_p(q~) q~ + K_v(q~) dq~          (no gravity term)

with every diagonal gain produced by its own self-organizing fuzzy (SOF) tuner
(§2.2: one per gain per joint, four for a 2-DOF arm) and clipped to the bounds of
Assumption 3.1.

Signal flow per sample (Figures 1-3, as the text describes them)
-----------------------------------------------------------------
Input section (§2.1), per joint ``i``:

* ``e = q_d - q``, ``de = e(t) - e(t - T)`` (``de = 0`` at the first sample,
  when there is no ``e(t - T)``);
* one scaling factor for ``e`` (``scale_e``), two for ``de`` -- ``scale_de_i``
  feeds Q_I and ``scale_de_f`` feeds Q_F (our reading of "two scaling factors");
* ``Q_I`` maps a scaled value ``x`` to ``{1, 2, 3, 4} = {Z, S, M, B}`` by the
  thresholds ``qi_z < qi_s < qi_m`` on ``|x|`` (``qi_sign="magnitude"``):
  ``Z: |x| < qi_z``, ``S: < qi_s``, ``M: < qi_m``, ``B`` otherwise.  With
  ``qi_sign="signed"`` the thresholds apply to ``x`` itself (negative -> Z);
* ``Q_F`` maps ``x`` to ``S_F = {-6, -5.5, ..., 6}``: clip to [-6, 6] and round
  to the nearest 0.5, halves away from zero (odd-symmetric, deterministic);
* the current gain is scaled (``scale_kp`` / ``scale_kv``) and Q_F-quantized
  into ``k_Q``.

SOF tuner (§2.2, Figure 3), per gain per joint -- see :class:`SofTuner`:

1. performance index ``P = table[e_QI - 1][de_QI - 1]`` (Table 1 for P gains,
   Table 2 for D gains; rows e, columns de);
2. past-states buffer: FIFO of the last ``past_buffer_depth`` values of ``k_Q``;
   its output is the oldest one, ``k_Q(t - D T)``; the current ``k_Q`` is pushed;
3. rule ``r = P + k_Q(t - D T)``, pushed into the rule buffer ``R1..R4``
   (``R1`` newest);
4. four triangular membership functions of half-width ``membership_width``
   centred at ``R1..R4``: ``mu_j(x) = max(0, 1 - |x - R_j| / w)``, evaluated at
   ``e_QF`` and ``de_QF``;
5. min inference ``G_j = min(mu_j(e_QF), mu_j(de_QF))``;
6. mean of maxima ``dk = (G_u R_u + G_{u-1} R_{u-1}) / 2`` with ``G_u``,
   ``G_{u-1}`` the two largest grades; **ties** are broken in favour of the more
   recent rule (smaller index ``j``), so the choice is deterministic;
7. output section (§2.3, eq. 1): ``k(t) = k(t - T) + dk * d_k``, clipped to
   ``[k_l, k_u]`` (Assumption 3.1).

The torque of eq. (3) uses the gains ``k(t)`` just updated at this sample.

Compiled core
-------------
Where the library compiled from ``native/sofpd_core.c`` is present (FMU builds
ship it; ``VARGAIN_NATIVE=0`` disables it) :class:`SofpdLaw` runs each sample
as one call of that core (:mod:`controller_fmu.laws.sofpd_native`): the same
float operations in the same order, so the torques and gains are identical to
the bit.  A step at the period of the previous one on numpy vectors of finite
values (the controller FMU's every sample) is a single call, input checks and
velocity source included; any other step (the first, a new ``h``, an input the
checks reject) runs :meth:`ControlLaw.step`, whose checks raise as before.
This module's Python stays the reference and the test oracle.

Open constants: defaults and how they were chosen
-------------------------------------------------
The paper gives the bounds (Table 4), initial gains (Table 5) and tables
(Tables 1-2) but none of the other constants.  Defaults (``default(2)``, the
Table 3 trajectory on the CICESE arm, T = 2.5 ms):

``k_pl, k_pu, k_vl, k_vu`` = 150, 1100, 10, 15
    Table 4.  ``kp0 = (150, 150)``, ``kv0 = (10, 10)``: Table 5.
``performance_index_p``, ``performance_index_d``
    Tables 1 and 2.
``scale_e = 6 / a_i`` = (7.63942, 68.8073) 1/rad (:func:`error_scaling`)
    The largest error of the Table 3 task is the initial one,
    ``q~(0) = a_i`` = 0.7854 / 0.0872 rad (robot at rest at 0), which then maps
    to the end of S_F; larger errors saturate at +-6.  Evaluated in double
    precision, not rounded.
``scale_de_f = scale_de_i = 6 / (||dq_d||_M T)`` = 6022.58 1/rad (:func:`rate_scaling`)
    With the printed ``||dq_d||_M`` = 0.3985 rad/s and T = 2.5 ms: a per-sample
    change of error as large as the fastest desired motion maps to the end of
    S_F.  The paper gives no reason for the two factors to differ, so both
    default to the same value; they remain separate parameters.
``qi_z, qi_s, qi_m`` = 0.1, 0.25, 3.0 (scaled units), ``qi_sign = "magnitude"``
    Z, S, M, B are magnitudes ("error is big", "approaching"), so Q_I uses
    ``|x|``; with "signed" a negative error of any size would read as Z and never
    tune.  With ``scale_e`` above, joint 1 reads Z below 13 mrad, S below
    33 mrad, M below 0.39 rad and B above; the S/M edge (about 1/25 of the
    initial error) is where Table 1 switches from lowering (-2) to raising (+4)
    the P gain, i.e. the error level the tuner regulates to while the arm moves.
    The B edge at half of S_F separates the initial transient from tracking.
``scale_kp = 2 / k_pu``, ``scale_kv = 2 / k_vu``
    ``k_Q`` is the past-state term added to the table entry.  Mapping the
    allowed range onto [0, 2] keeps it no larger than the smallest non-zero
    table entry, so that the *sign* of the rule follows the table: S errors
    (-2) give ``r <= 0`` (lower or hold the gain), M errors (+4 / +2) give
    ``r > 0`` (raise it).  With ``k_Q`` up to 6 the rule would be positive even
    for S errors and Table 1's negative entries would lose their meaning.  The
    positive past-state term makes the gain creep up while the error is steady
    (the Z column of both tables is 0).  (The paper says only that the tuned
    gains "are kept within the established range" (§4.4); Figures 8-9 are not
    in the text, so no gain shape is quoted from them.)  The rule holds for any
    bounds only with ``scale_kp = 2 / k_pu``: the host derives ``scale_kp`` and
    ``scale_kv`` from a run's ``k_pu``/``k_vu`` (:func:`derived_parameters`)
    unless the experiment sets them, and reports whether a value it sets
    disagrees.
``membership_width = 12`` (half-width at the base, S_F units)
    The span of S_F.  Rules lie in [-2, 6] and quantized inputs in [-6, 6], so
    every rule gets a non-zero grade for every input except the extreme corner:
    the tuner never stops merely because an input left a narrow support; the
    grades weight the rules by their distance to the current (e, de).
``past_buffer_depth = 4``
    Equal to the rule-buffer length, so the past state added to a new rule is
    the gain that was current when the oldest rule still in ``R1..R4`` was
    formed (a 10 ms "delay in reward", within the 2-5 samples usual for
    Procyk-Mamdani SOCs).
``rule_buffer_init = "gain"``
    ``R1..R4`` start at ``k_Q(k0)``, the rule a Z/Z input forms from the initial
    gain (so the first samples are not biased towards zero); ``"zero"`` is the
    alternative.  The past-states buffer always starts filled with ``k_Q(k0)``.
``d_kp = 0.3`` N m/rad, ``d_kv = 0.003`` N m s/rad
    ``(k_u - k_l) / (dk_max N)`` with ``dk_max`` the largest table entry (4 for
    P, 2 for D) and ``N`` = 800 samples (2 s): with the strongest correction the
    gain can cross its whole range in about 2 s, the rise time of the Table 3
    trajectory (``beta = 0.5``), so the tuner acts within one period of the
    1 rad/s sinusoid but does not chatter at the sample rate.
``sample_period = 0.0025`` s
    §4.3.  ``de`` is a per-sample difference, so the scalings are only valid
    for this period: ``step`` raises if ``h`` differs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller_fmu.laws import sofpd_native
from controller_fmu.laws.base import (
    ControlLaw,
    LawFields,
    LawOutput,
    check_choice,
    check_n,
    check_sample_period_matches,
    coerce_vector,
    param,
    required,
)
from vargain.errors import ParameterError
from vargain.validation import check_int, check_less, check_positive

copysign, floor = math.copysign, math.floor

#: Table 1 of the SOF-PD paper: performance index for P gains (rows e_QI, cols de_QI).
TABLE1_P: tuple[tuple[float, ...], ...] = (
    (0.0, 0.0, 0.0, 0.0),
    (0.0, -2.0, -2.0, -2.0),
    (0.0, 4.0, 4.0, 4.0),
    (0.0, 0.0, 2.0, 2.0),
)
#: Table 2 of the SOF-PD paper: performance index for D gains.
TABLE2_D: tuple[tuple[float, ...], ...] = (
    (0.0, 0.0, 0.0, 0.0),
    (0.0, -2.0, -2.0, -2.0),
    (0.0, 2.0, 2.0, 2.0),
    (0.0, 0.0, 0.0, 0.0),
)
SF_MAX = 6.0
N_RULES = 4
QI_SIGNS: tuple[str, ...] = ("magnitude", "signed")
RULE_INITS: tuple[str, ...] = ("gain", "zero")

#: Table 3 initial errors (a_i, rad) and the printed ``||dq_d||_M`` (§4.2, rad/s)
#: behind the default input scalings; T (s) is the paper's sample period (§4.3).
TABLE3_A: tuple[float, float] = (0.7854, 0.0872)
DQD_MAX = 0.3985
T_PAPER = 0.0025
#: Table 4 bounds (Assumption 3.1): the one place the SOF-PD defaults are written.
K_PL, K_PU, K_VL, K_VU = 150.0, 1100.0, 10.0, 15.0


def gain_scaling(k_u: float) -> float:
    """Scaling of a gain before Q_F, ``2 / k_u`` (``scale_kp``, ``scale_kv``; module docs)."""
    return 2.0 / float(k_u)


def error_scaling(a: tuple[float, ...]) -> tuple[float, ...]:
    """Scaling of e before Q_I/Q_F, ``6 / a_i`` (the initial error maps to the end of S_F)."""
    return tuple(SF_MAX / float(x) for x in a)


def rate_scaling(dqd_max: float, period: float) -> float:
    """Scaling of de before Q_I/Q_F, ``6 / (||dq_d||_M T)``."""
    return SF_MAX / (float(dqd_max) * float(period))


#: Parameters the module docs define from others: name -> (source parameter, rule, formula).
DERIVED: dict[str, tuple[str, Any, str]] = {
    "scale_kp": ("k_pu", gain_scaling, "2/k_pu"),
    "scale_kv": ("k_vu", gain_scaling, "2/k_vu"),
}


def derived_parameters(values: dict[str, Any]) -> dict[str, float]:
    """The derived parameters for the given FMU parameter ``values`` (defaults elsewhere).

    ``{"scale_kp": 2/k_pu, "scale_kv": 2/k_vu}`` with ``k_pu``/``k_vu`` from
    ``values`` or the Table 4 defaults.
    """
    defaults = {"k_pu": K_PU, "k_vu": K_VU}
    return {
        name: rule(float(values.get(src, defaults[src])))
        for name, (src, rule, _) in DERIVED.items()
    }


def quantize_f(x: float) -> float:
    """Q_F: map ``x`` to S_F = {-6, -5.5, ..., 6} (clip, round half away from 0)."""
    x = min(max(float(x), -SF_MAX), SF_MAX)
    return math.copysign(math.floor(2.0 * abs(x) + 0.5) / 2.0, x) + 0.0


def quantize_i(x: float, qi_z: float, qi_s: float, qi_m: float, sign: str = "magnitude") -> int:
    """Q_I: map ``x`` to {1, 2, 3, 4} = {Z, S, M, B} by thresholds on ``|x|``.

    With ``sign="signed"`` the thresholds apply to ``x`` (so ``x < qi_z`` is Z).
    """
    v = abs(x) if sign == "magnitude" else x
    if v < qi_z:
        return 1
    if v < qi_s:
        return 2
    if v < qi_m:
        return 3
    return 4


def triangle(x: float, centre: float, width: float) -> float:
    """Triangular membership of half-width ``width`` centred at ``centre``."""
    return max(0.0, 1.0 - abs(x - centre) / width)


def _check_table(name: str, table: Any) -> tuple[tuple[float, ...], ...]:
    try:
        arr = np.asarray(table, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(
            f"{name} must be a 4x4 table of numbers; got {name}={table!r}"
        ) from None
    if arr.shape != (4, 4):
        raise ParameterError(
            f"{name} must be a 4x4 table (rows e_QI, columns de_QI); got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} must be finite; got {name}={arr.tolist()}")
    return tuple(tuple(float(v) for v in row) for row in arr)


@dataclass(frozen=True)
class SofpdParams(LawFields):
    """Parameters of the SOF-PD controller (see the module docs for each default)."""

    kp0: tuple[float, ...] = required("N.m/rad", "initial P gains (Table 5)")
    kv0: tuple[float, ...] = required("N.m.s/rad", "initial D gains (Table 5)")
    scale_e: tuple[float, ...] = required("1/rad", "scaling factor of e before Q_I/Q_F (§2.1)")
    scale_de_i: tuple[float, ...] = required("1/rad", "scaling factor of de before Q_I (§2.1)")
    scale_de_f: tuple[float, ...] = required("1/rad", "scaling factor of de before Q_F (§2.1)")
    k_pl: float = param(K_PL, "N.m/rad", "lower bound of the P gains (Table 4, Assumption 3.1)")
    k_pu: float = param(K_PU, "N.m/rad", "upper bound of the P gains (Table 4, Assumption 3.1)")
    k_vl: float = param(K_VL, "N.m.s/rad", "lower bound of the D gains (Table 4, Assumption 3.1)")
    k_vu: float = param(K_VU, "N.m.s/rad", "upper bound of the D gains (Table 4, Assumption 3.1)")
    performance_index_p: tuple[tuple[float, ...], ...] = param(
        TABLE1_P, "1", "performance index table for P gains, rows e_QI, cols de_QI (Table 1)"
    )
    performance_index_d: tuple[tuple[float, ...], ...] = param(
        TABLE2_D, "1", "performance index table for D gains, rows e_QI, cols de_QI (Table 2)"
    )
    qi_z: float = param(0.1, "1", "Q_I: scaled |x| below this is Z (§2.1)")
    qi_s: float = param(0.25, "1", "Q_I: scaled |x| below this (and >= qi_z) is S (§2.1)")
    qi_m: float = param(3.0, "1", "Q_I: scaled |x| below this (and >= qi_s) is M, else B (§2.1)")
    qi_sign: str = param("magnitude", "", "Q_I input: 'magnitude' (|x|) or 'signed' (x)")
    scale_kp: float = param(
        gain_scaling(K_PU), "rad/(N.m)", "scaling of the P gain before Q_F (k_Q), 2/k_pu"
    )
    scale_kv: float = param(
        gain_scaling(K_VU), "rad/(N.m.s)", "scaling of the D gain before Q_F (k_Q), 2/k_vu"
    )
    membership_width: float = param(
        12.0, "1", "half-width of the 4 triangular membership functions (S_F units)"
    )
    past_buffer_depth: int = param(4, "1", "depth D of the past-states buffer of k_Q (Fig. 3)")
    rule_buffer_init: str = param("gain", "", "initial R1..R4: 'gain' (k_Q of k0) or 'zero'")
    d_kp: float = param(0.3, "N.m/rad", "reverse scaling factor d_k of the P gains (eq. 1)")
    d_kv: float = param(0.003, "N.m.s/rad", "reverse scaling factor d_k of the D gains (eq. 1)")
    sample_period: float = param(0.0025, "s", "sample period T the tuning is designed for (§4.3)")

    def __post_init__(self) -> None:
        n = check_n(self.n)
        for name in ("k_pl", "k_pu", "k_vl", "k_vu"):
            check_positive(name, getattr(self, name))
        check_less("k_pl", self.k_pl, "k_pu", self.k_pu)
        check_less("k_vl", self.k_vl, "k_vu", self.k_vu)
        for name, lo, hi in (("kp0", self.k_pl, self.k_pu), ("kv0", self.k_vl, self.k_vu)):
            vec = coerce_vector(self, name, n, positive=True)
            for i, v in enumerate(vec):
                if not lo <= v <= hi:
                    lname, hname = ("k_pl", "k_pu") if name == "kp0" else ("k_vl", "k_vu")
                    raise ParameterError(
                        f"{name} must lie in [{lname}, {hname}] = [{lo:g}, {hi:g}]; "
                        f"got {name}[{i + 1}]={v:g}"
                    )
        for name in ("performance_index_p", "performance_index_d"):
            object.__setattr__(self, name, _check_table(name, getattr(self, name)))
        for name in ("scale_e", "scale_de_i", "scale_de_f"):
            coerce_vector(self, name, n, positive=True)
        for name in ("qi_z", "qi_s", "qi_m"):
            check_positive(name, getattr(self, name))
        check_less("qi_z", self.qi_z, "qi_s", self.qi_s)
        check_less("qi_s", self.qi_s, "qi_m", self.qi_m)
        check_choice("qi_sign", self.qi_sign, QI_SIGNS)
        for name in ("scale_kp", "scale_kv", "membership_width", "d_kp", "d_kv", "sample_period"):
            check_positive(name, getattr(self, name))
        object.__setattr__(
            self, "past_buffer_depth", check_int("past_buffer_depth", self.past_buffer_depth, 1)
        )
        check_choice("rule_buffer_init", self.rule_buffer_init, RULE_INITS)
        self._check_shared()

    @classmethod
    def default(cls, n: int = 2, robot: str | None = None) -> SofpdParams:
        """Defaults for the Table 3 task on the CICESE arm (n=2), see module docs.

        For other ``n`` the joint-1 input scalings are used for every joint
        (generic, untuned) with the Table 4/5 gains.
        """
        n = check_n(n)
        if robot not in (None, "cicese2") and n == 2:
            raise ParameterError(
                f"SofpdParams.default is documented for robot='cicese2'; got robot={robot!r}"
            )
        scale_e = error_scaling(TABLE3_A)
        if n != 2:
            scale_e = (scale_e[0],) * n
        s_de = (rate_scaling(DQD_MAX, T_PAPER),) * n
        return cls(
            n=n,
            kp0=(K_PL,) * n,
            kv0=(K_VL,) * n,
            scale_e=scale_e,
            scale_de_i=s_de,
            scale_de_f=s_de,
        )


class SofTuner:
    """One self-organizing fuzzy gain tuner (§2.2, Figure 3, eq. 1).

    Parameters
    ----------
    table : 4x4 nested tuple
        Performance index table (rows e_QI, columns de_QI).
    k0, k_low, k_high : float
        Initial gain and bounds (Assumption 3.1).
    scale_k : float
        Gain scaling before Q_F (gives ``k_Q``).
    d_k : float
        Reverse scaling factor of eq. (1).
    width : float
        Half-width of the triangular membership functions.
    depth : int
        Past-states buffer depth.
    rule_init : {"gain", "zero"}
        Initial content of the rule buffer.
    """

    def __init__(
        self,
        table: tuple[tuple[float, ...], ...],
        k0: float,
        k_low: float,
        k_high: float,
        scale_k: float,
        d_k: float,
        width: float,
        depth: int,
        rule_init: str = "gain",
    ) -> None:
        self.table = table
        self.k0 = float(k0)
        self.k_low = float(k_low)
        self.k_high = float(k_high)
        self.scale_k = float(scale_k)
        self.d_k = float(d_k)
        self.width = float(width)
        self.depth = int(depth)
        self.rule_init = rule_init
        self.reset()

    def reset(self) -> None:
        """Return to the initial gain and buffers."""
        self.k = self.k0
        kq0 = quantize_f(self.scale_k * self.k0)
        self.past: tuple[float, ...] = (kq0,) * self.depth  # replaced, never mutated
        r0 = kq0 if self.rule_init == "gain" else 0.0
        self.rules: tuple[float, ...] = (r0,) * N_RULES
        self._last: tuple[Any, ...] | None = None

    @property
    def last(self) -> dict[str, Any]:
        """Every intermediate value of the last sample (for inspection and tests)."""
        if self._last is None:
            return {}
        k_q, p_index, past, rule, rules, mu_e, mu_de, grades, u, u1, dk, k_new = self._last
        return {
            "k_q": k_q,
            "p_index": p_index,
            "past": past,
            "rule": rule,
            "rules": list(rules),
            "mu_e": list(mu_e),
            "mu_de": list(mu_de),
            "G": list(grades),
            "u": u,
            "u1": u1,
            "dk": dk,
            "k": k_new,
        }

    def update(self, e_qi: int, de_qi: int, e_qf: float, de_qf: float) -> float:
        """Run one sample of the tuner and return the new gain ``k(t)``.

        The intermediate values of this sample are kept (see :attr:`last`).
        The arithmetic is written out for the paper's four rules R1..R4 (this
        runs 2n times per 2.5 ms sample) but is operation for operation that of
        :func:`quantize_f`, :func:`triangle` and a stable sort of the grades.
        """
        x = self.scale_k * self.k  # k_Q = Q_F(scale_k k), as quantize_f
        if x > SF_MAX:
            x = SF_MAX
        elif x < -SF_MAX:
            x = -SF_MAX
        k_q = math.copysign(math.floor(2.0 * abs(x) + 0.5) / 2.0, x) + 0.0
        p_index = self.table[e_qi - 1][de_qi - 1]  # Table 1 / Table 2
        buffer = self.past
        past = buffer[0]  # past-states buffer output k_Q(t - D T)
        self.past = (*buffer[1:], k_q)
        rule = p_index + past
        r1, r2, r3, _ = self.rules
        self.rules = (rule, r1, r2, r3)  # rule buffer R1..R4, R1 newest
        w = self.width
        # triangular memberships max(0, 1 - |x - R_j| / w), min inference G_j
        m_e0 = 1.0 - abs(e_qf - rule) / w
        m_e1 = 1.0 - abs(e_qf - r1) / w
        m_e2 = 1.0 - abs(e_qf - r2) / w
        m_e3 = 1.0 - abs(e_qf - r3) / w
        m_d0 = 1.0 - abs(de_qf - rule) / w
        m_d1 = 1.0 - abs(de_qf - r1) / w
        m_d2 = 1.0 - abs(de_qf - r2) / w
        m_d3 = 1.0 - abs(de_qf - r3) / w
        e0 = m_e0 if m_e0 > 0.0 else 0.0
        e1 = m_e1 if m_e1 > 0.0 else 0.0
        e2 = m_e2 if m_e2 > 0.0 else 0.0
        e3 = m_e3 if m_e3 > 0.0 else 0.0
        d0 = m_d0 if m_d0 > 0.0 else 0.0
        d1 = m_d1 if m_d1 > 0.0 else 0.0
        d2 = m_d2 if m_d2 > 0.0 else 0.0
        d3 = m_d3 if m_d3 > 0.0 else 0.0
        # min inference, G_j = min(mu_j(e_QF), mu_j(de_QF))
        g0 = e0 if e0 < d0 else d0
        g1 = e1 if e1 < d1 else d1
        g2 = e2 if e2 < d2 else d2
        g3 = e3 if e3 < d3 else d3
        grades = (g0, g1, g2, g3)
        # the two largest grades; ties go to the newest rule (smallest index)
        u, gu = 0, g0
        if g1 > gu:
            u, gu = 1, g1
        if g2 > gu:
            u, gu = 2, g2
        if g3 > gu:
            u, gu = 3, g3
        # second largest: the first maximum over the grades other than G_u
        if u == 0:
            u1, gu1 = 1, g1
        else:
            u1, gu1 = 0, g0
            if u != 1 and g1 > gu1:
                u1, gu1 = 1, g1
        if u != 2 and g2 > gu1:
            u1, gu1 = 2, g2
        if u != 3 and g3 > gu1:
            u1, gu1 = 3, g3
        rules = self.rules
        dk = (gu * rules[u] + gu1 * rules[u1]) / 2.0
        k_new = self.k + dk * self.d_k  # eq. (1)
        if k_new < self.k_low:  # Assumption 3.1
            k_new = self.k_low
        if k_new > self.k_high:
            k_new = self.k_high
        mu_e, mu_de = (e0, e1, e2, e3), (d0, d1, d2, d3)
        self._last = (k_q, p_index, past, rule, rules, mu_e, mu_de, grades, u, u1, dk, k_new)
        self.k = k_new
        return k_new

    def get_state(self) -> dict[str, Any]:
        """JSON-serialisable copy of the tuner state."""
        return {"k": self.k, "past": list(self.past), "rules": list(self.rules)}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state`."""
        past = [float(x) for x in state["past"]]
        rules = [float(x) for x in state["rules"]]
        if len(past) != self.depth or len(rules) != N_RULES:
            raise ParameterError(
                f"tuner state must have {self.depth} past values and {N_RULES} rules; "
                f"got {len(past)} and {len(rules)}"
            )
        self.k = float(state["k"])
        self.past = tuple(past)
        self.rules = tuple(rules)


class SofpdLaw(ControlLaw):
    """SOF-PD, eq. (3): ``tau = K_p(q~) q~ + K_v(q~) dq~`` with SOF-tuned gains.

    Parameters
    ----------
    params : SofpdParams
        Controller constants.
    gravity : callable, optional
        Ignored: eq. (3) has no gravity term (accepted for a uniform interface).
    """

    name = "sofpd"

    def __init__(self, params: SofpdParams, gravity: Any = None) -> None:
        if not isinstance(params, SofpdParams):
            raise ParameterError(f"params must be a SofpdParams; got {type(params).__name__}")
        super().__init__(params)
        p = params
        self._p_tuners = [
            SofTuner(
                p.performance_index_p,
                p.kp0[i],
                p.k_pl,
                p.k_pu,
                p.scale_kp,
                p.d_kp,
                p.membership_width,
                p.past_buffer_depth,
                p.rule_buffer_init,
            )
            for i in range(self.n)
        ]
        self._v_tuners = [
            SofTuner(
                p.performance_index_d,
                p.kv0[i],
                p.k_vl,
                p.k_vu,
                p.scale_kv,
                p.d_kv,
                p.membership_width,
                p.past_buffer_depth,
                p.rule_buffer_init,
            )
            for i in range(self.n)
        ]
        self._e_prev: list[float] | None = None
        # hot-path copies of the constants (validated in SofpdParams)
        self._tuner_pairs = tuple(zip(self._p_tuners, self._v_tuners, strict=True))
        self._tuners = (*self._p_tuners, *self._v_tuners)
        self._qi = (p.qi_z, p.qi_s, p.qi_m, p.qi_sign == "magnitude")
        self._scale_e = p.scale_e
        self._scale_de_i = p.scale_de_i
        self._scale_de_f = p.scale_de_f
        # the compiled sample (None: this module's Python runs it)
        self._core = (
            sofpd_native.SofpdCore(p, list(self._tuners)) if sofpd_native.available() else None
        )

    @property
    def native(self) -> bool:
        """True if the samples run in the compiled core (see the module docs)."""
        return self._core is not None

    @property
    def p_tuners(self) -> list[SofTuner]:
        """The P-gain tuners of joints 1..n (their ``k``, ``past``, ``rules`` are current).

        With the compiled core the state lives in C and is copied into the
        tuner objects when this is read; their :attr:`SofTuner.last` is then
        not kept.
        """
        self._sync_tuners()
        return self._p_tuners

    @property
    def v_tuners(self) -> list[SofTuner]:
        """The D-gain tuners of joints 1..n (see :attr:`p_tuners`)."""
        self._sync_tuners()
        return self._v_tuners

    def _sync_tuners(self) -> None:
        core = self._core
        if core is not None:
            self._e_prev = core.store_tuners(list(self._tuners))
            self._velocity.q_prev = core.q_prev()

    def step(self, q: Any, dq: Any, qd: Any, dqd: Any, h: float) -> LawOutput:
        """Compute the torque for one sample (see :meth:`ControlLaw.step`)."""
        core = self._core
        if core is None:
            return super().step(q, dq, qd, dqd, h)
        if type(h) is float and h == self._h_checked and core.run(q, dq, qd, dqd):
            self._steps += 1
            tau, kp, kv = core.outputs.copy()  # rows of one fresh array
            return LawOutput(tau=tau, kp=kp, kv=kv)
        return self._checked_step(q, dq, qd, dqd, h)

    def step_lists(self, q: Any, dq: Any, qd: Any, dqd: Any, h: float) -> list[list[float]]:
        """:meth:`step` as ``[tau, kp, kv]`` lists of floats (see :meth:`ControlLaw.step_lists`)."""
        core = self._core
        if core is not None and type(h) is float and h == self._h_checked:
            rows = core.sample(q, dq, qd, dqd)
            if rows is not None:
                self._steps += 1
                return rows
        return super().step_lists(q, dq, qd, dqd, h)

    def bind_inputs(self, q: Any, dq: Any, qd: Any, dqd: Any) -> None:
        """Let the compiled core read these arrays in place (:meth:`ControlLaw.bind_inputs`)."""
        if self._core is not None:
            self._core.bind_inputs(q, dq, qd, dqd)

    def _checked_step(self, q: Any, dq: Any, qd: Any, dqd: Any, h: float) -> LawOutput:
        """:meth:`ControlLaw.step` (checks, velocity in Python) around the core's state."""
        core = self._core
        assert core is not None
        self._velocity.q_prev = core.q_prev()
        out = super().step(q, dq, qd, dqd, h)
        core.set_q_prev(self._velocity.q_prev)
        core.set_period(self._h_checked)
        return out

    def get_state(self) -> dict[str, Any]:
        """Return the whole internal state (see :meth:`ControlLaw.get_state`)."""
        self._sync_tuners()
        return super().get_state()

    def _check_h(self, h: float) -> None:
        check_sample_period_matches(h, self.params.sample_period)

    def input_section(self, i: int, e: float, de: float) -> tuple[int, int, float, float]:
        """Scale and quantize joint ``i``'s ``e`` and ``de`` (§2.1).

        Q_I is written out (operation for operation :func:`quantize_i`); Q_F is
        :func:`quantize_f`.

        Returns
        -------
        tuple
            ``(e_QI, de_QI, e_QF, de_QF)``.
        """
        qi_z, qi_s, qi_m, magnitude = self._qi
        xe = self._scale_e[i] * e
        xd = self._scale_de_i[i] * de
        ve = abs(xe) if magnitude else xe
        vd = abs(xd) if magnitude else xd
        e_qi = 1 if ve < qi_z else 2 if ve < qi_s else 3 if ve < qi_m else 4
        de_qi = 1 if vd < qi_z else 2 if vd < qi_s else 3 if vd < qi_m else 4
        # Q_F written out, operation for operation quantize_f (clip, round half away)
        x = xe
        if x > SF_MAX:
            x = SF_MAX
        elif x < -SF_MAX:
            x = -SF_MAX
        e_qf = copysign(floor(2.0 * abs(x) + 0.5) / 2.0, x) + 0.0
        x = self._scale_de_f[i] * de
        if x > SF_MAX:
            x = SF_MAX
        elif x < -SF_MAX:
            x = -SF_MAX
        return e_qi, de_qi, e_qf, copysign(floor(2.0 * abs(x) + 0.5) / 2.0, x) + 0.0

    def _compute(
        self, q: np.ndarray, v: np.ndarray, qd: np.ndarray, dqd: np.ndarray, h: float
    ) -> LawOutput:
        core = self._core
        if core is not None:  # the same sample in one native call
            tau, kp, kv = core.step(q, v, qd, dqd)
            return LawOutput(tau=tau, kp=kp, kv=kv)
        e_list = (qd - q).tolist()
        de_v = (dqd - v).tolist()
        e_prev = e_list if self._e_prev is None else self._e_prev
        kp_list = []
        kv_list = []
        tau_list = []
        for i, (p_tuner, v_tuner) in enumerate(self._tuner_pairs):
            e_i = e_list[i]
            inputs = self.input_section(i, e_i, e_i - e_prev[i])
            kp_i = p_tuner.update(*inputs)
            kv_i = v_tuner.update(*inputs)
            kp_list.append(kp_i)
            kv_list.append(kv_i)
            tau_list.append(kp_i * e_i + kv_i * de_v[i])  # eq. (3)
        self._e_prev = e_list
        return LawOutput(tau=np.array(tau_list), kp=np.array(kp_list), kv=np.array(kv_list))

    def _reset_extra(self) -> None:
        self._e_prev = None
        for t in self._tuners:
            t.reset()
        if self._core is not None:
            self._core.load_tuners(list(self._tuners), None)
            self._core.set_q_prev(None)

    def _get_extra(self) -> dict[str, Any]:
        return {
            "e_prev": None if self._e_prev is None else list(self._e_prev),
            "p_tuners": [t.get_state() for t in self._p_tuners],
            "v_tuners": [t.get_state() for t in self._v_tuners],
        }

    def _snapshot_extra(self) -> Any:
        if self._core is not None:
            return self._core.snapshot()
        # e_prev and the past/rule tuples are replaced, never mutated
        return (self._e_prev, tuple([(t.k, t.past, t.rules) for t in self._tuners]))

    def _restore_extra(self, extra: Any) -> None:
        if self._core is not None:
            self._core.restore(extra)
            return
        self._e_prev, tuners = extra
        for t, (k, past, rules) in zip(self._tuners, tuners, strict=True):
            t.k, t.past, t.rules = k, past, rules

    def _set_extra(self, extra: dict[str, Any]) -> None:
        ep = extra["e_prev"]
        self._e_prev = None if ep is None else [float(x) for x in ep]
        for t, s in zip(self._p_tuners, extra["p_tuners"], strict=True):
            t.set_state(s)
        for t, s in zip(self._v_tuners, extra["v_tuners"], strict=True):
            t.set_state(s)
        if self._core is not None:
            self._core.load_tuners(list(self._tuners), self._e_prev)
            self._core.set_q_prev(self._velocity.q_prev)  # set_state restored it first
