"""Paper claims: their TOML keys, load-time checks and verdicts.

A claim is a ``[[claims]]`` table of an experiment file (``kind``, ``text`` and
the arguments its kind reads).  :func:`claim_from_table` validates one while
the experiment loads (:mod:`orchestrator.studies.experiments`);
:func:`check_claims` evaluates every claim of an experiment against the run
metrics of ``summary.json`` (:mod:`orchestrator.studies.runs`).
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from orchestrator.tomlcheck import check_keys
from orchestrator.tomlcheck import where as _where
from vargain.errors import ConfigurationError

if TYPE_CHECKING:
    from orchestrator.studies.experiments import Experiment

CLAIM_KINDS = (
    "l2_less",
    "gains_within",
    "max_tau_within",
    "l2_ratio_below",
    "cartesian_l2_less",
    "completed",
    "printed_values",
    "l2_largest",
    "gain_max_above",
    "max_tau_exceeds",
)

CLAIM_KEYS = {
    "kind",
    "text",
    "a",
    "b",
    "run",
    "runs",
    "window",
    "kp",
    "kv",
    "limits",
    "ratio",
    "per_joint",
    "quantity",
    "printed",
    "tol",
    "gain",
    "above",
    "quantifier",
    "tolerance",
    "note",
    "by_construction",
}


@dataclass(frozen=True)
class Claim:
    """A paper claim checked against ``summary.json``."""

    kind: str
    text: str
    args: dict[str, Any] = field(default_factory=dict)


#: Quantities of a ``printed_values`` claim (see :func:`check_claims`).
PRINTED_QUANTITIES = (
    "kp_initial",
    "kp_final",
    "kv_initial",
    "kv_final",
    "kv_max",
    "max_abs_tau",
    "l2_ratio",
)


def check_claim_args(kind: str, args: dict[str, Any], source: str, where: str) -> None:
    """Types of the claim keys that the verdict logic reads."""
    for key in ("tolerance", "note", "by_construction"):
        if key in args and not isinstance(args[key], str):
            raise ConfigurationError(f"{_where(source, where)}.{key} must be a string")
    if "quantifier" in args and args["quantifier"] not in ("all", "any"):
        raise ConfigurationError(
            f"{_where(source, where)}.quantifier must be 'all' or 'any'; got {args['quantifier']!r}"
        )
    if kind == "printed_values":
        for key in ("run", "quantity", "printed", "tol"):
            if key not in args:
                raise ConfigurationError(f"{_where(source, where)}: printed_values needs {key!r}")
        if args["quantity"] not in PRINTED_QUANTITIES:
            raise ConfigurationError(
                f"{_where(source, where)}.quantity must be one of {', '.join(PRINTED_QUANTITIES)}; "
                f"got {args['quantity']!r}"
            )
        if args["quantity"] == "l2_ratio" and "b" not in args:
            raise ConfigurationError(f"{_where(source, where)}: quantity 'l2_ratio' needs 'b'")
        printed = args["printed"]
        tol = args["tol"]
        if not isinstance(printed, list) or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in printed
        ):
            raise ConfigurationError(f"{_where(source, where)}.printed must be a list of numbers")
        tols = tol if isinstance(tol, list) else [tol]
        if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and x >= 0 for x in tols):
            raise ConfigurationError(
                f"{_where(source, where)}.tol must be a number >= 0 or a list of them"
            )
        if isinstance(tol, list) and len(tol) != len(printed):
            raise ConfigurationError(
                f"{_where(source, where)}.tol must have as many entries as printed"
            )


def claim_from_table(
    cl: Any, source: str, where: str, *, runs: Collection[str], windows: Collection[str]
) -> Claim:
    """Validate one ``[[claims]]`` table; ``runs`` and ``windows`` are the experiment's names."""
    if not isinstance(cl, dict):
        raise ConfigurationError(f"{_where(source, where)} must be a table")
    check_keys(cl, CLAIM_KEYS, _where(source, where))
    kind = cl.get("kind")
    if kind not in CLAIM_KINDS:
        raise ConfigurationError(
            f"{_where(source, where)}.kind must be one of {', '.join(CLAIM_KINDS)}; got {kind!r}"
        )
    args = {k: v for k, v in cl.items() if k not in ("kind", "text")}
    for k in ("a", "b", "run"):
        if k in args and args[k] not in runs:
            raise ConfigurationError(
                f"{_where(source, where)}.{k} names unknown controller run {args[k]!r}"
            )
    for r in args.get("runs", []):
        if r not in runs:
            raise ConfigurationError(f"{_where(source, where)}.runs names unknown run {r!r}")
    check_claim_args(kind, args, source, where)
    if "window" in args and args["window"] not in windows and args["window"] != "whole":
        raise ConfigurationError(
            f"{_where(source, where)}.window must be 'whole' or one of "
            f"{', '.join(windows) or '(none defined)'}; got {args['window']!r}"
        )
    return Claim(kind=kind, text=str(cl.get("text", kind)), args=args)


def _l2_of(metrics: dict[str, Any], window: str, per_joint: bool) -> Any:
    if window == "whole":
        return metrics["l2_per_joint"] if per_joint else metrics["l2"]
    w = metrics["l2_windows"][window]
    return w["l2_per_joint"] if per_joint else w["l2"]


def _quantity(runs: dict[str, dict[str, Any]], a: dict[str, Any]) -> np.ndarray:
    """Per-joint value of ``a["quantity"]`` for run ``a["run"]``."""
    q = a["quantity"]
    m = runs[a["run"]]
    if q == "kv_max":
        return np.array([r[1] for r in m["kv_range"]])
    if q == "l2_ratio":
        window = a.get("window", "whole")
        return np.asarray(_l2_of(m, window, True)) / np.asarray(
            _l2_of(runs[a["b"]], window, True)
        )
    if q not in PRINTED_QUANTITIES:
        raise ValueError(f"unknown quantity {q!r}")
    return np.asarray(m[q], dtype=float)


def _fmt(v: Any) -> str:
    return ", ".join(f"{x:.4g}" for x in np.atleast_1d(v))


def _evaluate(kind: str, a: dict[str, Any], runs: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Verdict of one claim: ``ok``, ``detail`` and, where they exist, ``printed``/``value``."""
    printed = value = ""
    if kind == "l2_less":
        window = a.get("window", "whole")
        others = [a["b"]] if "b" in a else list(a["runs"])
        la = _l2_of(runs[a["a"]], window, False)
        lbs = {r: _l2_of(runs[r], window, False) for r in others}
        quant = a.get("quantifier", "all")
        hits = [la < lb for lb in lbs.values()]
        ok = all(hits) if quant == "all" else any(hits)
        detail = f"L2 ({window}) {a['a']} = {la:.6g} rad vs " + ", ".join(
            f"{r} = {v:.6g} rad" for r, v in lbs.items()
        )
        if quant == "any":
            detail += " (smaller than at least one)"
        value = f"{la:.4g} rad"
    elif kind == "l2_ratio_below":
        window = a.get("window", "whole")
        per_joint = bool(a.get("per_joint", True))
        la = np.atleast_1d(_l2_of(runs[a["a"]], window, per_joint))
        lb = np.atleast_1d(_l2_of(runs[a["b"]], window, per_joint))
        ratio = la / lb
        ok = bool(np.all(ratio < float(a["ratio"])))
        value = ", ".join(f"{100 * r:.1f} %" for r in ratio)
        printed = f"< {100 * float(a['ratio']):.4g} %"
        detail = f"{a['a']}/{a['b']} L2 ratio ({window}{', per joint' if per_joint else ''}) = {value}"
    elif kind == "l2_largest":
        window = a.get("window", "whole")
        la = _l2_of(runs[a["a"]], window, False)
        lbs = {r: _l2_of(runs[r], window, False) for r in a["runs"]}
        ok = all(la > lb for lb in lbs.values())
        detail = f"L2 ({window}) {a['a']} = {la:.6g} rad vs " + ", ".join(
            f"{r} = {v:.6g} rad" for r, v in lbs.items()
        )
        value = f"{la:.4g} rad, rank {1 + sum(lb > la for lb in lbs.values())} of {1 + len(lbs)}"
        printed = "largest"
    elif kind == "printed_values":
        got = _quantity(runs, a)
        want = np.asarray(a["printed"], dtype=float)
        tol = np.broadcast_to(np.asarray(a["tol"], dtype=float), want.shape)
        dev = got - want
        ok = bool(np.all(np.abs(dev) <= tol))
        printed = _fmt(want)
        value = _fmt(got)
        rel = [f"{100 * d / w:+.1f} %" if w else f"{d:+.3g}" for d, w in zip(dev, want, strict=True)]
        detail = (
            f"{a['quantity']} of {a['run']}: {value} vs printed {printed} "
            f"(deviation {', '.join(rel)}; tolerance ±{_fmt(tol)})"
        )
    elif kind == "gains_within":
        m = runs[a["run"]]
        ok = True
        parts = []
        for gain in ("kp", "kv"):
            if gain in a:
                lo, hi = a[gain]
                rng = m[f"{gain}_range"]
                inside = all(lo - 1e-9 <= r[0] and r[1] <= hi + 1e-9 for r in rng)
                ok = ok and inside
                parts.append(
                    f"{gain} ranges {[[round(x, 4) for x in r] for r in rng]} in [{lo}, {hi}]"
                )
        detail = "; ".join(parts)
    elif kind == "gain_max_above":
        m = runs[a["run"]]
        gain = a.get("gain", "kp")
        highs = [r[1] for r in m[f"{gain}_range"]]
        ok = any(h > float(a["above"]) for h in highs)
        value = _fmt(highs)
        printed = f"> {a['above']:g} on some joint"
        detail = f"max {gain} of {a['run']} per joint = {value} (threshold {a['above']:g})"
    elif kind in ("max_tau_within", "max_tau_exceeds"):
        limits = np.asarray(a["limits"], dtype=float)
        worst = {r: runs[r]["max_abs_tau"] for r in a["runs"]}
        within = {r: bool(np.all(np.asarray(v) <= limits + 1e-9)) for r, v in worst.items()}
        ok = all(within.values()) if kind == "max_tau_within" else not any(within.values())
        value = "; ".join(f"{r}: {_fmt(v)}" for r, v in worst.items())
        printed = ("≤ " if kind == "max_tau_within" else "> ") + _fmt(limits) + " N m"
        detail = f"max |tau| [N m] {value}"
    elif kind == "cartesian_l2_less":
        ratio = float(a.get("ratio", 1.0))
        la = runs[a["a"]]["cartesian_l2"]
        lbs = {r: runs[r]["cartesian_l2"] for r in a["runs"]}
        ok = all(la < ratio * lb for lb in lbs.values())
        value = ", ".join(f"{100 * la / v:.1f} % of {r}" for r, v in lbs.items())
        printed = f"< {100 * ratio:.4g} %" if ratio != 1.0 else "less"
        detail = f"Cartesian L2 {a['a']} = {la:.4g} m vs " + ", ".join(
            f"{r} = {v:.4g} m" for r, v in lbs.items()
        )
    elif kind == "completed":
        ok = all(m.get("completed", False) for m in runs.values())
        detail = ""
    else:  # pragma: no cover - validated at load time
        raise ValueError(f"unknown claim kind {kind!r}")
    return {"ok": bool(ok), "detail": detail, "printed": printed, "value": value}


def check_claims(exp: Experiment, runs: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Evaluate every claim of ``exp`` against the run metrics.

    Each verdict carries ``status``: ``"reproduced"``, ``"not reproduced"`` or,
    for a claim the TOML marks ``by_construction`` (it holds for every state of
    the shipped code, so the simulation cannot contradict it),
    ``"holds by construction"`` -- such a claim is reported, but it is not
    evidence for the paper.  A by-construction claim whose check fails is
    ``"not reproduced"`` (a bug in the construction).
    """
    verdicts = []
    for claim in exp.claims:
        a = claim.args
        try:
            v = _evaluate(claim.kind, a, runs)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            v = {"ok": False, "detail": f"could not be evaluated: {exc!r}", "printed": "", "value": ""}
        ok = v["ok"]
        construction = a.get("by_construction", "")
        status = (
            ("holds by construction" if construction else "reproduced") if ok else "not reproduced"
        )
        verdicts.append(
            {
                "kind": claim.kind,
                "text": claim.text,
                "reproduced": bool(ok),
                "status": status,
                "detail": v["detail"],
                "printed": v["printed"],
                "value": v["value"],
                "tolerance": a.get("tolerance", ""),
                "note": a.get("note", ""),
                "by_construction": construction,
            }
        )
    return verdicts


