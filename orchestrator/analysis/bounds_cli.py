"""Command-line entry points ``vargain bound sofpd`` and ``vargain bound sinh``.

The lead wires these plain functions into the ``vargain`` CLI::

    vargain bound sofpd [--robot cicese2 | --paper-constants] [--kpl --kpu --kvl --kvu
                        --r --epsilon --alpha] [--r-search] [--json] [--plot FILE]
    vargain bound sinh  [--robot rotradi3] [--shape sinh|pd] [--kpu ...] [--fraction F]
                        [--eps0 E] [--json]

``bound sofpd`` evaluates Proposition 3.1 at ``--alpha``; without it, it searches
alpha for the smallest ultimate bound (and, with ``--r-search``, r over
``logspace(0, 8, 33)``).  ``bound sinh`` checks the section 6 design of the
SINH paper against (11) and (23).  Output: a readable table, or JSON with every
quantity by its paper symbol (``--json``).  Bad input gives a one-line error on
stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from typing import Any

import numpy as np

import controller_fmu.laws.sofpd as sofpd_law
from vargain.errors import ConfigurationError, ParameterError

__all__ = ["bound_sinh_main", "bound_sofpd_main"]


class _Parser(argparse.ArgumentParser):
    """ArgumentParser that raises instead of exiting (one-line error, exit 2)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise ParameterError(message)


def _fail(prog: str, exc: Exception) -> int:
    msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    print(f"{prog}: error: {msg}", file=sys.stderr)
    return 2


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _table(rows: list[tuple[str, Any]]) -> str:
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"{k.ljust(w)}  {_fmt(v)}" for k, v in rows)


def bound_sofpd_main(argv: list[str] | None = None) -> int:
    """``vargain bound sofpd``: SOF-PD Proposition 3.1 certificate / alpha search.

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0 on success, 2 on bad input.
    """
    prog = "vargain bound sofpd"
    p = _Parser(prog=prog, description="SOF-PD uniform ultimate bound (Prop. 3.1).")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--robot", default=None, help="compute constants from this URDF robot")
    src.add_argument(
        "--paper-constants", action="store_true", help="use the paper's section 4.2 constants"
    )
    p.add_argument("--kpl", type=float, default=sofpd_law.K_PL)
    p.add_argument("--kpu", type=float, default=sofpd_law.K_PU)
    p.add_argument("--kvl", type=float, default=sofpd_law.K_VL)
    p.add_argument("--kvu", type=float, default=sofpd_law.K_VU)
    p.add_argument("--r", type=float, default=5e4)
    p.add_argument("--epsilon", type=float, default=0.9999)
    p.add_argument("--alpha", type=float, default=None, help="evaluate this alpha (no search)")
    p.add_argument("--r-search", action="store_true", help="also search r in logspace(0, 8)")
    p.add_argument(
        "--maxima",
        choices=("sup", "euclidean", "signed"),
        default="sup",
        help="trajectory-maxima definition with --robot",
    )
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--plot", default=None, metavar="FILE", help="save bound-vs-alpha PNG")
    try:
        args = p.parse_args(argv)
        from orchestrator.analysis import sofpd_certificate as cert_mod
        from orchestrator.analysis import sofpd_search as search_mod

        gains = dict(
            k_pl=args.kpl,
            k_pu=args.kpu,
            k_vl=args.kvl,
            k_vu=args.kvu,
            r=args.r,
            epsilon=args.epsilon,
        )
        if args.robot is None or args.paper_constants:
            source = "paper"
            inp = replace(cert_mod.PAPER_SOFPD_INPUTS, **gains)
        else:
            source = f"computed:{args.robot}"
            inp = cert_mod.sofpd_inputs_from_robot(
                args.robot, maxima_definition=args.maxima, **gains
            )
        out: dict[str, Any] = {"constants": source, "inputs": inp.to_dict()}
        if args.alpha is not None:
            cert = cert_mod.sofpd_certificate(inp, args.alpha)
            out["mode"] = "evaluate"
        else:
            cert = search_mod.sofpd_best_alpha(inp)
            out["mode"] = "search"
            out["feasible_alpha_intervals"] = search_mod.sofpd_feasible_alpha_intervals(inp)
        out["certificate"] = None if cert is None else cert.to_dict()
        if args.r_search:
            out["tuning"] = search_mod.sofpd_tune(inp, np.logspace(0, 8, 33)).to_dict()
        if args.plot:
            search_mod.plot_sofpd_bound_vs_alpha(inp, args.plot, mark_alpha=args.alpha)
            out["plot"] = args.plot
    except (ParameterError, ConfigurationError, ValueError, OSError) as exc:
        return _fail(prog, exc)
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    lines = [f"SOF-PD Proposition 3.1 ({out['mode']}, constants: {source})"]
    rows = [(k, v) for k, v in out["inputs"].items()]
    if cert is None:
        rows.append(("result", "no alpha: k_vl <= d2 = k_c ||dqd||_M, alpha_2 <= 0"))
    else:
        c = cert
        rows += [
            ("alpha", c.alpha),
            ("alpha_1 (10)", c.alpha_1),
            ("alpha_2 (19)", c.alpha_2),
            ("d1 (12)", c.d1),
            ("d2 (12)", c.d2),
            ("k1 (9)", c.k1),
            ("k2 (9)", c.k2),
            ("k3 (20)", c.k3),
            ("b (21)", c.b),
            ("mu (25)", c.mu),
            ("sqrt(k1/k2) r (28)", c.mu_limit),
            ("ultimate bound (29)", c.ultimate_bound),
            ("(27) alpha < min(alpha_1, alpha_2)", c.cond_27),
            ("(28) mu < sqrt(k1/k2) r", c.cond_28),
            ("feasible", c.feasible),
        ]
    if "feasible_alpha_intervals" in out:
        iv = out["feasible_alpha_intervals"]
        rows.append(("feasible alpha", ", ".join(f"({a:.6g}, {b:.6g})" for a, b in iv) or "none"))
    if "tuning" in out:
        t = out["tuning"]
        rows.append(("r search: feasible any", t["feasible_any"]))
        rows.append(("r search: r_min", t["r_min"]))
        if t["best"]:
            rows.append(("r search: best bound", t["best"]["ultimate_bound"]))
    lines.append(_table(rows))
    if args.plot:
        lines.append(f"plot written to {args.plot}")
    print("\n".join(lines))
    return 0


def bound_sinh_main(argv: list[str] | None = None) -> int:
    """``vargain bound sinh``: SINH/PDv conditions (11), (23)-(24) and bound (29).

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0 on success, 2 on bad input.
    """
    prog = "vargain bound sinh"
    p = _Parser(prog=prog, description="SINH/PDv stability conditions for designed gains.")
    p.add_argument("--robot", default="rotradi3")
    p.add_argument("--shape", choices=("sinh", "pd"), default="sinh")
    p.add_argument("--qd", type=float, nargs="+", default=None, help="set-point, rad")
    p.add_argument("--q0", type=float, nargs="+", default=[0.0], help="start, rad")
    p.add_argument("--kpu", type=float, nargs="+", default=None, help="k_pu per joint")
    p.add_argument("--fraction", type=float, default=0.8)
    p.add_argument("--dq-max", type=float, nargs="+", default=None, help="velocity range")
    p.add_argument("--eps0", type=float, default=None, help="check this eps0")
    p.add_argument("--json", action="store_true", help="print JSON")
    try:
        args = p.parse_args(argv)
        from orchestrator.analysis.sinh import sinh_designed_gains_check

        q0 = args.q0[0] if len(args.q0) == 1 else args.q0
        rep = sinh_designed_gains_check(
            args.shape,
            robot=args.robot,
            qd=args.qd,
            q0=q0,
            k_pu=args.kpu,
            fraction=args.fraction,
            dq_max=args.dq_max,
            eps0=args.eps0,
        )
    except (ParameterError, ConfigurationError, ValueError, OSError) as exc:
        return _fail(prog, exc)
    d = rep.to_dict()
    if args.json:
        print(json.dumps(d, indent=2))
        return 0
    c = rep.certificate
    rows = [
        ("shape", rep.shape),
        ("a (32)", ", ".join(f"{x:.5g}" for x in rep.a)),
        ("b (31)", ", ".join(f"{x:.5g}" for x in rep.b)),
        ("k_p at initial error", ", ".join(f"{x:.5g}" for x in rep.kp_at_initial_error)),
        ("k_v max (33)", ", ".join(f"{x:.5g}" for x in rep.kv_max)),
    ]
    rows += [(k, v) for k, v in c.inputs.to_dict().items() if v is not None]
    rows += [
        ("eps bound of (11)", c.eps_max_11),
        ("D1 (24)", c.D1),
        ("D2 (24)", c.D2),
        ("eps0 bound of (23)", c.eps0_max_23),
        ("eps0 checked", c.eps0),
        ("(11) holds", c.cond_11),
        ("(23) holds", c.cond_23),
        ("satisfied", c.satisfied),
        ("error bound (29)", c.error_bound_29),
        ("(29) inside design error range", rep.range_consistent),
    ]
    print(f"SINH/PDv stability conditions ({args.robot})")
    print(_table(rows))
    return 0
