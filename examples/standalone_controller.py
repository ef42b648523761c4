"""Drive one vargain controller FMU alone with fmpy, from a CSV of its inputs.

No plant, no reference, no vargain orchestrator: the FMU is used the way any
FMI tool would use it.  ``pd_inputs.csv`` (next to this file) holds
``time, q[1], q[2], dq[1], dq[2], qd[1], qd[2], dqd[1], dqd[2]`` sampled
every 10 ms; fmpy interpolates them linearly to the FMU's 2.5 ms
communication step (the controller refuses any other step: its
``sample_period`` parameter is 2.5 ms).  The law is evaluated with the
*measured* velocity (``velocity_source = "measured"``) so that the printed
torque is exactly ``tau = Kp (qd - q) + Kv (dqd - dq)``.

Timing: fmpy sets the inputs at t_k, calls ``fmi2DoStep(t_k, h)`` and
records the outputs under t_{k+1}.  The controller evaluates its law on the
inputs it has when it steps, so the row at t_{k+1} shows
``tau(inputs(t_k))`` — one communication step of delay, as in any
co-simulation master that does not order direct-feedthrough FMUs (row 0 is
the law on the inputs at t = 0).

Usage::

    python examples/standalone_controller.py [--fmu fmus/pd2.fmu] [--csv FILE]
                                             [--plot tau.png] [--every 4]

The FMU is built into ``fmus/`` first if missing (``vargain build pd2``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
STEP = 0.0025  # s, the controller's sample period


def load_inputs(csv: Path) -> np.ndarray:
    """The CSV as the structured array ``fmpy.simulate_fmu(input=...)`` expects."""
    with csv.open() as fh:
        names = fh.readline().strip().split(",")
    data = np.loadtxt(csv, delimiter=",", skiprows=1, ndmin=2)
    if data.shape[1] != len(names) or names[0] != "time":
        raise ValueError(f"{csv}: expected a 'time' column first and one column per input")
    dtype = np.dtype([(n, np.float64) for n in names])
    return np.array([tuple(row) for row in data], dtype=dtype)


def run(fmu: Path, inputs: np.ndarray) -> np.ndarray:
    """Simulate the controller FMU over the time span of ``inputs``; return fmpy's result."""
    from fmpy import simulate_fmu

    stop = float(inputs["time"][-1])
    return simulate_fmu(
        str(fmu),
        start_time=0.0,
        stop_time=stop,
        output_interval=STEP,  # the communication step of a co-simulation FMU
        input=inputs,
        start_values={"velocity_source": "measured"},
        output=["tau[1]", "tau[2]", "kp[1]", "kp[2]", "kv[1]", "kv[2]"],
    )


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--fmu", default="fmus/pd2.fmu", help="controller FMU (default fmus/pd2.fmu)"
    )
    parser.add_argument("--csv", default=str(HERE / "pd_inputs.csv"), help="input CSV")
    parser.add_argument("--plot", default=None, help="write a PNG of tau(t) here")
    parser.add_argument("--every", type=int, default=4, help="print every N-th row (default 4)")
    args = parser.parse_args(argv)
    fmu = Path(args.fmu)
    if not fmu.is_file():
        from orchestrator.fmu_build import build_all

        build_all(fmu.parent, [fmu.stem])
    inputs = load_inputs(Path(args.csv))
    result = run(fmu, inputs)
    print(f"{'t [s]':>8} {'tau[1] [N m]':>14} {'tau[2] [N m]':>14}")
    for row in result[:: max(1, args.every)]:
        print(f"{row['time']:8.4f} {row['tau[1]']:14.6f} {row['tau[2]']:14.6f}")
    print(
        f"gains: kp = ({result['kp[1]'][-1]:g}, {result['kp[2]'][-1]:g}) N m/rad, "
        f"kv = ({result['kv[1]'][-1]:g}, {result['kv[2]'][-1]:g}) N m s/rad"
    )
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.5))
        for i in (1, 2):
            ax.plot(result["time"], result[f"tau[{i}]"], label=f"tau[{i}]")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("tau [N m]")
        ax.set_title(f"{fmu.name} driven by {Path(args.csv).name}")
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.plot, dpi=100)
        print(f"plot: {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
