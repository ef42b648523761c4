"""The ``vargain`` command line.

``vargain build``      build every FMU into ``fmus/`` (or ``--out DIR``): the pythonfmu FMUs
                       and, in ``fmus/standalone/``, the standalone (compiled C) FMUs
``vargain list``       list the shipped experiments
``vargain run EXP``    run an experiment and write its results (the main job)
``vargain bound ...``  stability certificates and gain-bound tuning
``vargain sweep SPEC`` parameter sweeps on Dask
``vargain tune SPEC``  tune FMU parameters of one run with Optuna on Dask
``vargain export-ssp`` write an experiment as an SSP 1.0 package
``vargain bench``      benchmarks (not tests)

User mistakes (bad files, bad values) print one line ``vargain: error: ...``
to stderr and exit with status 2; a run that fails during simulation exits
with status 1 after writing what it recorded.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from vargain.errors import ConfigurationError, OutputError, ParameterError, SimulationError

DEFAULT_FMU_DIR = Path("fmus")


def _cmd_build(args: argparse.Namespace) -> int:
    from orchestrator.fmu_build import build_all
    from orchestrator.fmu_build.standalone import build_all_standalone

    paths = build_all(Path(args.out), args.fmu or None, force=args.force, progress=True)
    paths += build_all_standalone(Path(args.out), args.fmu or None, force=args.force, progress=True)
    for p in paths:
        print(p)
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    from orchestrator.studies.experiments import list_experiments

    for name, description in list_experiments():
        print(f"{name:16s} {description}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from orchestrator.studies.runs import run_experiment_cli

    return run_experiment_cli(args)


def _cmd_bound(args: argparse.Namespace) -> int:
    from orchestrator.analysis import bounds_cli

    rest = list(args.rest)
    if "--experiment" in rest or any(a.startswith("--experiment=") for a in rest):
        from orchestrator.studies.certificates import bound_experiment_main

        return bound_experiment_main(args.which, rest)
    if args.which == "sofpd":
        return bounds_cli.bound_sofpd_main(rest)
    return bounds_cli.bound_sinh_main(rest)


def _cmd_sweep(args: argparse.Namespace) -> int:
    from orchestrator.batch.cli import sweep_cli

    return sweep_cli(args)


def _cmd_tune(args: argparse.Namespace) -> int:
    from orchestrator.tuning import tune_cli

    return tune_cli(args)


def _cmd_export_ssp(args: argparse.Namespace) -> int:
    from orchestrator.studies.ssp_export import export_ssp_cli

    return export_ssp_cli(args)


def _cmd_bench(args: argparse.Namespace) -> int:
    from orchestrator.benchmarks.harness import bench_cli

    return bench_cli(args)


def _fmu_kind_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--fmu-kind",
        choices=("pythonfmu", "standalone"),
        default="pythonfmu",
        help="which FMUs: pythonfmu (default) or standalone (compiled C, fmus/standalone/; "
        "pythonfmu where a component has no standalone FMU)",
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every sub-command."""
    parser = argparse.ArgumentParser(
        prog="vargain",
        description="Variable-gain robot controllers (SOF-PD, PDv, SINHv) as FMI co-simulation FMUs.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "build", help="build the FMUs (pythonfmu, and standalone in fmus/standalone/)"
    )
    p.add_argument("--out", default=str(DEFAULT_FMU_DIR), help="output folder (default: fmus/)")
    p.add_argument("--force", action="store_true", help="rebuild even if up to date")
    p.add_argument("fmu", nargs="*", help="FMU names (default: all)")
    p.set_defaults(func=_cmd_build)

    p = sub.add_parser("list", help="list the shipped experiments")
    p.set_defaults(func=_cmd_list)

    p = sub.add_parser("run", help="run an experiment (TOML name or path) and report it")
    p.add_argument("experiment", help="experiment name (see `vargain list`), TOML or .ssp file")
    p.add_argument("--out", default=None, help="output folder (default: results/EXPERIMENT/)")
    p.add_argument("--fmus", default=str(DEFAULT_FMU_DIR), help="FMU folder (built if missing)")
    p.add_argument(
        "--mode",
        choices=("sampled", "jacobi"),
        default=None,
        help="stepping mode (default: the experiment's, else sampled)",
    )
    p.add_argument("--stop-time", type=float, default=None, help="override the stop time (s)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    _fmu_kind_option(p)
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser(
        "bound",
        help="stability certificates (sofpd | sinh); see `vargain bound sofpd -h`",
        add_help=False,
    )
    p.add_argument("which", choices=("sofpd", "sinh"))
    p.add_argument("rest", nargs=argparse.REMAINDER)
    p.set_defaults(func=_cmd_bound)

    p = sub.add_parser("sweep", help="run a parameter sweep on Dask")
    p.add_argument("spec", help="sweep TOML file or shipped sweep name")
    p.add_argument("--out", default=None, help="output folder (default: results/sweeps/NAME/)")
    p.add_argument("--fmus", default=str(DEFAULT_FMU_DIR))
    p.add_argument(
        "--scheduler", default=None, help="tcp://HOST:PORT of an existing Dask scheduler"
    )
    p.add_argument(
        "--workers", type=int, default=None, help="local worker processes (default: cores)"
    )
    p.add_argument("--csv", action="store_true", help="also write results.csv")
    p.add_argument("--traces", action="store_true", help="also write per-run traces")
    p.add_argument(
        "--dashboard", default=None, metavar="ADDR", help="embedded cluster's dashboard (:8787)"
    )
    p.add_argument(
        "--batch-seconds", type=float, default=None, metavar="S",
        help="worker time per task the runs are batched to (default 2)",
    )  # fmt: skip
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("tune", help="tune FMU parameters of one experiment run (Optuna on Dask)")
    p.add_argument("spec", help="tuning TOML file or shipped spec name")
    p.add_argument("--out", default=None, help="output folder (default: results/tunes/NAME/)")
    p.add_argument(
        "--trials", type=int, default=None, help="total finished trials (default: the spec's)"
    )
    p.add_argument("--fmus", default=str(DEFAULT_FMU_DIR))
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--workers", type=int, default=None, help="local worker processes (default: cores)"
    )
    where.add_argument(
        "--scheduler", default=None, help="tcp://HOST:PORT of an existing Dask scheduler"
    )
    p.add_argument(
        "--storage",
        default=None,
        help="Optuna storage URL (default: sqlite:///OUT/study.db)",
    )
    p.add_argument(
        "--no-simulate",
        action="store_true",
        help="skip re-running the best point and the defaults for the figure",
    )
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=_cmd_tune)

    p = sub.add_parser("export-ssp", help="write an experiment as an SSP 1.0 package")
    p.add_argument("experiment")
    p.add_argument("--out", required=True, help="output .ssp file")
    p.add_argument("--controller", default=None, help="which controller run of the experiment")
    p.add_argument("--fmus", default=str(DEFAULT_FMU_DIR))
    _fmu_kind_option(p)
    p.set_defaults(func=_cmd_export_ssp)

    p = sub.add_parser("bench", help="benchmarks (real-time factor, overhead, memory)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--fmus", default=str(DEFAULT_FMU_DIR))
    p.add_argument("--quick", action="store_true", help="fewer repeats and shorter runs")
    p.add_argument(
        "--long",
        type=float,
        default=None,
        metavar="SECONDS",
        help="instead: one long run (e.g. 3600 = 1 h, 1.44 M steps) with RSS sampling",
    )
    p.set_defaults(func=_cmd_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``vargain`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ConfigurationError, ParameterError, FileNotFoundError, KeyError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"vargain: error: {msg}", file=sys.stderr)
        return 2
    except SimulationError as exc:
        print(f"vargain: simulation failed: {exc}", file=sys.stderr)
        return 1
    except OutputError as exc:
        print(f"vargain: output error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("vargain: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
