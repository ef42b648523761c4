"""Paper claims: their TOML keys, load-time checks and verdicts.

A claim is a ``[[claims]]`` table of an experiment file (``kind``, ``text`` and
the arguments its kind reads), validated into a :class:`Claim` record while the
experiment loads (:mod:`orchestrator.studies.experiments`);
:func:`check_claims` evaluates every claim of an experiment against the run
metrics of ``summary.json`` (:mod:`orchestrator.studies.runs`).
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Collection
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
from pydantic import AfterValidator, model_validator
from pydantic.dataclasses import dataclass

from orchestrator.tomlcheck import RECORD, Bool, Name, Number, Text, fail

if TYPE_CHECKING:
    from orchestrator.studies.experiments import Experiment

Kind = Literal[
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
]
Quantity = Literal[
    "kp_initial", "kp_final", "kv_initial", "kv_final", "kv_max", "max_abs_tau", "l2_ratio"
]
CLAIM_KINDS: tuple[str, ...] = typing.get_args(Kind)
#: Quantities of a ``printed_values`` claim (see :func:`check_claims`).
PRINTED_QUANTITIES: tuple[str, ...] = typing.get_args(Quantity)


def _tolerance(v: Any) -> Any:
    """``tol``: a number >= 0 or a list of them (one per printed value)."""
    items = v if isinstance(v, (list, tuple)) else [v]
    if v is not None and not all(
        isinstance(x, (int, float)) and not isinstance(x, bool) and x >= 0 for x in items
    ):
        raise fail(f"must be a number >= 0 or a list of them; got {v!r}")
    return tuple(float(x) for x in v) if isinstance(v, (list, tuple)) else v


@dataclass(frozen=True, config=RECORD)
class Claim:
    """A paper claim checked against ``summary.json`` (one ``[[claims]]`` table).

    ``kind`` says which verdict logic reads it (:func:`check_claims`); the
    other keys are that kind's arguments (:attr:`args`).
    """

    kind: Kind
    text: Text = ""
    a: Name | None = None
    b: Name | None = None
    run: Name | None = None
    runs: tuple[Name, ...] | None = None
    window: Name | None = None
    kp: tuple[Number, Number] | None = None
    kv: tuple[Number, Number] | None = None
    limits: tuple[Number, ...] | None = None
    ratio: Number | None = None
    per_joint: Bool | None = None
    quantity: Quantity | None = None
    printed: tuple[Number, ...] | None = None
    tol: Annotated[Any, AfterValidator(_tolerance)] = None
    gain: Literal["kp", "kv"] | None = None
    above: Number | None = None
    bound_of: Name | None = None
    quantifier: Literal["all", "any"] | None = None
    tolerance: Text | None = None
    note: Text | None = None
    by_construction: Text | None = None

    @model_validator(mode="after")
    def _rules(self) -> Claim:
        if not self.text:
            object.__setattr__(self, "text", self.kind)
        if self.kind == "gain_max_above" and (self.above is None) == (self.bound_of is None):
            raise fail("gain_max_above needs exactly one of 'above' or 'bound_of'", sep=": ")
        if self.kind == "printed_values":
            for key in ("run", "quantity", "printed", "tol"):
                if getattr(self, key) is None:
                    raise fail(f"printed_values needs {key!r}", sep=": ")
            if self.quantity == "l2_ratio" and self.b is None:
                raise fail("quantity 'l2_ratio' needs 'b'", sep=": ")
            if isinstance(self.tol, tuple) and len(self.tol) != len(self.printed or ()):
                raise fail("must have as many entries as printed", at=("tol",))
        return self

    @property
    def args(self) -> dict[str, Any]:
        """The keys the TOML gives besides ``kind`` and ``text``."""
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if f.name not in ("kind", "text") and getattr(self, f.name) is not None
        }

    def check_names(
        self, runs: Collection[str], windows: Collection[str], at: tuple[str | int, ...] = ()
    ) -> None:
        """Run and window names must be the experiment's (raises :func:`fail` at ``at``)."""
        for k in ("a", "b", "run", "bound_of"):
            name = getattr(self, k)
            if name is not None and name not in runs:
                raise fail(f"names unknown controller run {name!r}", at=(*at, k))
        for r in self.runs or ():
            if r not in runs:
                raise fail(f"names unknown run {r!r}", at=(*at, "runs"))
        if self.window is not None and self.window not in windows and self.window != "whole":
            raise fail(
                f"must be 'whole' or one of {', '.join(windows) or '(none defined)'}; "
                f"got {self.window!r}",
                at=(*at, "window"),
            )

    def to_dict(self) -> dict[str, Any]:
        """The TOML table of this claim."""
        return {"kind": self.kind, "text": self.text, **self.args}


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
        return np.asarray(_l2_of(m, window, True)) / np.asarray(_l2_of(runs[a["b"]], window, True))
    if q not in PRINTED_QUANTITIES:
        raise ValueError(f"unknown quantity {q!r}")
    return np.asarray(m[q], dtype=float)


def _fmt(v: Any) -> str:
    return ", ".join(f"{x:.4g}" for x in np.atleast_1d(v))


def _bounds(exp: Experiment, run: str) -> dict[str, tuple[float, float]]:
    """``{"kp": (k_pl, k_pu), "kv": (k_vl, k_vu)}`` of a run's controller (empty: no bounds)."""
    from orchestrator.studies.parameters import run_parameters

    p = run_parameters(exp, run)
    out = {}
    for gain, lo, hi in (("kp", "k_pl", "k_pu"), ("kv", "k_vl", "k_vu")):
        if lo in p and hi in p:
            out[gain] = (float(p[lo]), float(p[hi]))
    return out


def _evaluate(
    kind: str, a: dict[str, Any], runs: dict[str, dict[str, Any]], exp: Experiment
) -> dict[str, Any]:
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
        detail = (
            f"{a['a']}/{a['b']} L2 ratio ({window}{', per joint' if per_joint else ''}) = {value}"
        )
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
        rel = [
            f"{100 * d / w:+.1f} %" if w else f"{d:+.3g}" for d, w in zip(dev, want, strict=True)
        ]
        detail = (
            f"{a['quantity']} of {a['run']}: {value} vs printed {printed} "
            f"(deviation {', '.join(rel)}; tolerance ±{_fmt(tol)})"
        )
    elif kind == "gains_within":
        m = runs[a["run"]]
        ok = True
        parts = []
        bounds = _bounds(exp, a["run"])
        for gain in ("kp", "kv"):
            if gain in a or gain in bounds:
                lo, hi = a.get(gain, bounds.get(gain))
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
        if "above" in a:
            above, source = float(a["above"]), ""
        else:  # the upper gain bound of another run, read from its parameters
            above = _bounds(exp, a["bound_of"])[gain][1]
            source = f", the {gain} upper bound of {a['bound_of']}"
        ok = any(h > above for h in highs)
        value = _fmt(highs)
        printed = f"> {above:g} on some joint"
        detail = f"max {gain} of {a['run']} per joint = {value} (threshold {above:g}{source})"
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
            v = _evaluate(claim.kind, a, runs, exp)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            v = {
                "ok": False,
                "detail": f"could not be evaluated: {exc!r}",
                "printed": "",
                "value": "",
            }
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
