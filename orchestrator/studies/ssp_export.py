"""One controller run of an experiment as an SSP 1.0 package (``vargain export-ssp``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from orchestrator.engine.ssp import write_ssp
from orchestrator.studies.experiments import load_experiment
from orchestrator.studies.runs import system_spec
from vargain.errors import ConfigurationError


def export_ssp(
    exp: Any,
    run_name: str,
    out_file: Path | str,
    fmu_dir: Path | str,
    *,
    stop_time: float | None = None,
    mode: str | None = None,
    fmu_kind: str = "pythonfmu",
) -> Path:
    """Write one controller run of an experiment as an SSP 1.0 archive.

    Parameters
    ----------
    exp : Experiment
        A loaded experiment (:func:`orchestrator.studies.experiments.load_experiment`).
    run_name : str
        Which controller run (``exp.run_names()``).
    out_file : path
        The ``.ssp`` file to write (parent folders are created).
    fmu_dir : path
        FMU folder; missing or stale FMUs are built there.
    stop_time : float, optional
        DefaultExperiment stop time, s (default: the experiment's).
    mode : str, optional
        Stepping mode recorded in the vargain annotation (default: the
        experiment's); other tools ignore it.
    fmu_kind : {"pythonfmu", "standalone"}
        Which FMUs the package holds (standalone: compiled C where a component
        has one, docs/standalone.md).

    Returns
    -------
    Path
        ``out_file``.

    Raises
    ------
    ConfigurationError
        Unknown run, unknown parameter, or an ``.ssd`` that would not validate.
    """
    spec = system_spec(exp, run_name, Path(fmu_dir), mode=mode, fmu_kind=fmu_kind)
    return write_ssp(
        spec,
        out_file,
        name=f"{exp.name}-{run_name}",
        stop_time=float(exp.stop_time if stop_time is None else stop_time),
        metadata={"experiment": exp.name, "run": run_name, "robot": exp.robot},
    )


def export_ssp_cli(args: Any) -> int:
    """``vargain export-ssp EXPERIMENT --out FILE [--controller RUN] [--fmus DIR]``."""
    exp = load_experiment(args.experiment)
    if exp.include:
        raise ConfigurationError(
            f"experiment {exp.name} only includes others ({', '.join(exp.include)}); "
            "export one of them"
        )
    run = args.controller
    if run is None:
        if len(exp.controllers) != 1:
            raise ConfigurationError(
                f"experiment {exp.name} has {len(exp.controllers)} controller runs; choose one "
                f"with --controller ({', '.join(exp.run_names())})"
            )
        run = exp.controllers[0].name
    path = export_ssp(
        exp, run, Path(args.out), Path(args.fmus), fmu_kind=getattr(args, "fmu_kind", "pythonfmu")
    )
    print(path)
    return 0
