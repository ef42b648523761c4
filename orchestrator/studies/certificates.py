"""The stability theory of a run, with the parameters it simulated.

For every controller run whose law a paper certifies, :func:`run_certificate`
evaluates the paper's conditions on the run's own parameters
(:func:`orchestrator.studies.parameters.run_parameters`: law defaults, the
experiment's values, derived ones) and puts the bound beside the error the run
measured:

* SOF-PD (seed 000, Proposition 3.1): Assumption 3.1 on the gain bounds
  (``0 < k_pl < k_pu``, ``0 < k_vl < k_vu``, every gain of the run inside them),
  ``k_vl > d2`` (so that ``alpha_2`` of (19) is positive), the best ``alpha`` of
  (27) at the paper's ``r``, ``epsilon``, condition (28) and the ultimate bound
  (29) on ``||(q~, dq~)||``, against the largest ``||(q~, dq~)||`` after the
  transient (the ``transient`` window of the experiment, if any);
* PDv / SINHv (seed 002): conditions (11) and (23)-(24) and bound (29)
  ``||q~(t)|| <= sqrt(k_pu/k_pl) ||q~(0)||`` against the largest ``||q~(t)||``.

Robot constants are computed from the experiment's robot (its URDF, cached per
process: :func:`orchestrator.analysis.robot_constants.robot_constants`), or the
paper's section 4.2 constants with ``constants="paper"``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from orchestrator.studies.parameters import derivation_checks, law_of, run_parameters
from vargain.errors import ParameterError

if TYPE_CHECKING:
    from orchestrator.engine.master import SimulationResult
    from orchestrator.studies.experiments import Experiment

__all__ = ["measured_errors", "run_certificate"]

#: Constants of the SOF-PD analysis that are not simulated (section 4.2 of the paper).
SOFPD_R, SOFPD_EPSILON = 5e4, 0.9999


def _check(name: str, holds: bool, detail: str) -> dict[str, Any]:
    return {"name": name, "holds": bool(holds), "detail": detail}


def _num(x: Any) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def measured_errors(exp: Experiment, result: SimulationResult) -> dict[str, Any]:
    """``t``, ``e`` = q~ and ``de`` = dq~ (None if velocities are not recorded) of a run."""
    n = exp.n
    e = result.signal("reference", "qd", n) - result.signal("plant", "q", n)
    try:
        de = result.signal("reference", "dqd", n) - result.signal("plant", "dq", n)
    except (KeyError, ValueError):
        de = None
    return {"t": np.asarray(result.time), "e": e, "de": de}


def _after(exp: Experiment) -> float:
    return float(exp.windows["transient"][1]) if "transient" in exp.windows else 0.0


def _sofpd(
    exp: Experiment,
    p: dict[str, Any],
    trace: dict[str, Any] | None,
    metrics: dict[str, Any],
    constants: str,
) -> dict[str, Any]:
    from orchestrator.analysis import sofpd_certificate as cert
    from orchestrator.analysis.sofpd_search import sofpd_best_alpha

    bounds = {k: float(p[k]) for k in ("k_pl", "k_pu", "k_vl", "k_vu")}
    gains = {**bounds, "r": SOFPD_R, "epsilon": SOFPD_EPSILON}
    checks = [
        _check(
            "Assumption 3.1: 0 < k_pl < k_pu and 0 < k_vl < k_vu",
            0 < bounds["k_pl"] < bounds["k_pu"] and 0 < bounds["k_vl"] < bounds["k_vu"],
            "k_p in [{k_pl:g}, {k_pu:g}] N m/rad, k_v in [{k_vl:g}, {k_vu:g}] N m s/rad".format(
                **bounds
            ),
        )
    ]
    for gain, lo, hi in (("kp", "k_pl", "k_pu"), ("kv", "k_vl", "k_vu")):
        rng = metrics.get(f"{gain}_range")
        if rng:
            inside = all(bounds[lo] - 1e-9 <= a and b <= bounds[hi] + 1e-9 for a, b in rng)
            checks.append(
                _check(
                    f"Assumption 3.1: every {gain} of the run in [{lo}, {hi}]",
                    inside,
                    f"measured {gain} ranges {[[round(x, 4) for x in r] for r in rng]}",
                )
            )
    out: dict[str, Any] = {"theory": "SOF-PD, Proposition 3.1 (seed 000)", "parameters": gains}
    if not checks[0]["holds"]:
        out.update(checks=checks, holds=False, ultimate_bound=None)
        return out
    if constants == "paper":
        inp = replace(cert.PAPER_SOFPD_INPUTS, **gains)
        out["constants"] = "paper (section 4.2)"
    else:
        inp = cert.sofpd_inputs_from_robot(exp.robot, **gains)
        out["constants"] = f"computed from the {exp.robot} URDF and the Table 3 maxima"
    alpha_1, alpha_2, d1, d2 = cert.sofpd_alpha_bounds(inp)
    checks.append(
        _check(
            "k_vl > d2 = k_c ||dqd||_M (alpha_2 of (19) > 0)",
            bounds["k_vl"] > d2,
            f"k_vl = {bounds['k_vl']:g}, d2 = {d2:.6g}",
        )
    )
    best = sofpd_best_alpha(inp) if bounds["k_vl"] > d2 else None
    if best is None:
        out.update(checks=checks, holds=False, ultimate_bound=None, alpha=None)
    else:
        checks += [
            _check(
                "(27) alpha < min(alpha_1, alpha_2)",
                best.cond_27,
                f"alpha = {best.alpha:.6g}, alpha_1 = {alpha_1:.6g}, alpha_2 = {alpha_2:.6g}",
            ),
            _check(
                "(28) mu < sqrt(k1/k2) r",
                best.cond_28,
                f"mu = {best.mu:.6g}, sqrt(k1/k2) r = {best.mu_limit:.6g} (r = {SOFPD_R:g})",
            ),
        ]
        out.update(
            checks=checks,
            alpha=best.alpha,
            holds=all(c["holds"] for c in checks),
            ultimate_bound=_num(best.ultimate_bound),
            bound_of="||(q~, dq~)|| (rad, rad/s), eq. (29)",
        )
    if trace is not None and trace["de"] is not None:
        after = _after(exp)
        sel = trace["t"] >= after
        x = np.hstack([trace["e"][sel], trace["de"][sel]])
        measured = float(np.max(np.linalg.norm(x, axis=1))) if len(x) else math.nan
        out["measured"] = {
            "quantity": f"max ||(q~, dq~)|| for t >= {after:g} s",
            "value": _num(measured),
            "max_error_norm": _num(np.max(np.linalg.norm(trace["e"][sel], axis=1)))
            if len(x)
            else None,
        }
        bound = out.get("ultimate_bound")
        out["inside"] = None if bound is None or not math.isfinite(measured) else measured <= bound
    return out


def _sinh(
    exp: Experiment, law: str, p: dict[str, Any], trace: dict[str, Any] | None, metrics: dict
) -> dict[str, Any]:
    from controller_fmu import gain_design
    from orchestrator.analysis.robot_constants import robot_constants
    from orchestrator.analysis.sinh import SinhBoundInputs, sinh_certificate
    from robot_models.model import load_robot

    n = exp.n
    a = np.array([float(p[f"a[{i + 1}]"]) for i in range(n)])
    b = np.array([float(p[f"b[{i + 1}]"]) for i in range(n)])
    d = np.array([float(p[f"d[{i + 1}]"]) for i in range(n)])
    out: dict[str, Any] = {
        "theory": f"{law.upper()}, conditions (11), (23)-(24), bound (29) (seed 002)"
    }
    if trace is None or not len(trace["e"]):
        out.update(checks=[], holds=None, error_bound_29=None)
        return out
    e0 = np.abs(trace["e"][0])
    kp0 = gain_design.exponential_gain(a, b, e0)  # eq. (30) at the initial error
    kv_rng = metrics.get("kv_range")
    kv_max = max(r[1] for r in kv_rng) if kv_rng else float(np.max(d))
    const = robot_constants(exp.robot)
    visc = np.asarray(const.viscous if const.viscous else load_robot(exp.robot).viscous, float)
    inp = SinhBoundInputs(
        k_pl=float(np.min(kp0)),
        k_pu=float(np.max(np.exp(b))),
        k_vl=float(np.min(d)),
        k_vu=max(kv_max, float(np.min(d))),
        k_c1=const.k_c,
        lambda_min_M=const.lambda_min_M,
        lambda_max_M=const.lambda_max_M,
        b_min=float(np.min(visc)),
        b_max=float(np.max(visc)),
        error_norm=float(np.linalg.norm(e0)),
        error0_norm=float(np.linalg.norm(e0)),
    )
    c = sinh_certificate(inp)
    checks = [
        _check(
            "(11) k_pl lmin/lmax^2 > eps0^2",
            c.cond_11,
            f"k_pl = {inp.k_pl:.6g} (eq. (30) at ||q~(0)||), eps0 = {c.eps0:.6g}, "
            f"sqrt(k_pl lmin)/lmax = {c.eps_max_11:.6g}",
        ),
        _check(
            "(23)-(24) 4 k_pl (k_vl + b_l)/(D1 + D2) > eps0",
            c.cond_23,
            f"left side {c.eps0_max_23:.6g} with D1 = {c.D1:.6g}, D2 = {c.D2:.6g}, "
            f"k_vl = {inp.k_vl:g}, k_vu = {inp.k_vu:.6g} (max k_v of the run)",
        ),
    ]
    bound = float(c.error_bound_29)
    out.update(
        constants=f"computed from the {exp.robot} URDF",
        parameters={k: getattr(inp, k) for k in ("k_pl", "k_pu", "k_vl", "k_vu")},
        checks=checks,
        holds=c.satisfied,
        ultimate_bound=_num(bound),
        bound_of="||q~(t)|| for every t (rad), eq. (29)",
    )
    measured = float(np.max(np.linalg.norm(trace["e"], axis=1)))
    out["measured"] = {"quantity": "max ||q~(t)|| over the run", "value": _num(measured)}
    out["inside"] = bool(measured <= bound)
    return out


def run_certificate(
    exp: Experiment,
    run: str,
    trace: dict[str, Any] | None = None,
    metrics: dict[str, Any] | None = None,
    *,
    constants: str = "computed",
) -> dict[str, Any] | None:
    """The certificate of run ``run``'s parameters beside its measured error (None: no theory).

    Parameters
    ----------
    exp : Experiment
    run : str
        Controller run name.
    trace : dict, optional
        :func:`measured_errors` of the run (without it no measured error is compared).
    metrics : dict, optional
        The run's ``summary.json`` metrics (the gain ranges are checked against the bounds).
    constants : {"computed", "paper"}
        Robot constants from the URDF, or the SOF-PD paper's section 4.2 ones.
    """
    c = exp.controller(run)
    law = law_of(c.fmu)
    if law is None or law[0] not in ("sofpd", "pdv", "sinhv"):
        return None
    try:
        return _certificate(exp, run, law[0], trace, metrics, constants)
    except (ParameterError, ValueError, KeyError, ArithmeticError) as exc:
        return {"theory": law[0], "holds": None, "checks": [], "note": f"not evaluated: {exc}"}


def _certificate(
    exp: Experiment,
    run: str,
    law: str,
    trace: dict[str, Any] | None,
    metrics: dict[str, Any] | None,
    constants: str,
) -> dict[str, Any]:
    c = exp.controller(run)
    p = run_parameters(exp, run)
    metrics = metrics or {}
    if law == "sofpd":
        if exp.reference is None or "table3" not in exp.reference.fmu:
            return {
                "theory": "SOF-PD, Proposition 3.1 (seed 000)",
                "holds": None,
                "checks": [],
                "note": "not evaluated: the trajectory maxima of (12) are those of Table 3",
            }
        out = _sofpd(exp, p, trace, metrics, constants)
    else:
        out = _sinh(exp, law, p, trace, metrics)
    out["derived"] = derivation_checks(c.fmu, dict(c.parameters))
    return out


def bound_experiment_main(which: str, argv: list[str]) -> int:
    """``vargain bound sofpd --experiment NAME [--run RUN]``: the certificate of a run's parameters.

    Prints, per selected SOF-PD run of the experiment, the conditions of
    Proposition 3.1 on the run's own gain bounds (law defaults, the
    experiment's values, derived ones) and the ultimate bound; ``--results
    DIR`` (the output folder of ``vargain run``) adds the measured error of
    each run from its ``summary.json``.  Returns 0, or 2 on bad input.
    """
    import argparse
    import json
    import sys
    from pathlib import Path

    from orchestrator.studies.experiments import load_experiment
    from orchestrator.studies.report import certificate_lines
    from vargain.errors import ConfigurationError, ParameterError

    prog = f"vargain bound {which}"
    p = argparse.ArgumentParser(prog=prog, description="certificate of an experiment's runs")
    p.add_argument("--experiment", required=True, help="shipped experiment name or TOML path")
    p.add_argument("--run", default=None, help="one controller run (default: every SOF-PD run)")
    p.add_argument(
        "--paper-constants", action="store_true", help="the paper's section 4.2 constants"
    )
    p.add_argument(
        "--results", default=None, help="output folder of `vargain run` (measured error)"
    )
    p.add_argument("--json", action="store_true", help="print JSON")
    args = p.parse_args(argv)
    try:
        if which != "sofpd":
            raise ConfigurationError(
                f"--experiment is for SOF-PD (Proposition 3.1); `vargain run` writes the "
                f"{which} certificate of each run (it needs the run's initial error)"
            )
        exp = load_experiment(args.experiment)
        names = [args.run] if args.run else exp.run_names()
        runs: dict[str, Any] = {}
        done: dict[str, Any] = {}
        if args.results:
            summary_path = Path(args.results) / "summary.json"
            if not summary_path.is_file():
                raise ConfigurationError(f"{summary_path} does not exist (run `vargain run` first)")
            summary = json.loads(summary_path.read_text())
            runs, done = summary["runs"], summary.get("certificates", {})
        out = {}
        for name in names:
            law = law_of(exp.controller(name).fmu)
            if law is None or law[0] != "sofpd":
                if args.run:
                    raise ConfigurationError(f"run {name!r} of {exp.name} is not a SOF-PD run")
                continue
            measured = done.get(name, {})
            cert = run_certificate(
                exp,
                name,
                None,
                runs.get(name),
                constants="paper" if args.paper_constants else "computed",
            )
            if cert is not None and measured.get("measured"):
                cert["measured"] = measured["measured"]
                bound, value = cert.get("ultimate_bound"), measured["measured"].get("value")
                cert["inside"] = None if bound is None or value is None else value <= bound
            out[name] = cert
        if not out:
            raise ConfigurationError(f"experiment {exp.name} has no SOF-PD run")
    except (ConfigurationError, ParameterError, ValueError, OSError) as exc:
        print(f"{prog}: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print("\n".join(certificate_lines(out)).strip())
    return 0
