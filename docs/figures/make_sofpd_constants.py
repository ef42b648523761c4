"""Figure of the `sofpd-constants` sweep (docs/controllers.md).

vargain sweep sofpd-constants --out results/sweeps/sofpd-constants --csv
python docs/figures/make_sofpd_constants.py results/sweeps/sofpd-constants/results.csv
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

K_PU, K_VU = 1100.0, 15.0


def main(path: str, out: str = "docs/figures/sofpd_constants.png") -> None:
    rows = list(csv.DictReader(open(path)))
    cols = [c for c in rows[0] if c.startswith("controller.")]
    base = rows[0]
    labels, l2, at_bound = [], [], []
    for r in rows:
        changed = [
            f"{c[11:]}={float(r[c]):.3g}"
            for c in cols
            if not np.isclose(float(r[c]), float(base[c]))
        ]
        labels.append(changed[0] if changed else "defaults")
        l2.append(float(r["l2"]))
        kpf = [float(r["kp_final_1"]), float(r["kp_final_2"])]
        at_bound.append(all(abs(k - K_PU) < 1e-6 for k in kpf))
    fig, ax = plt.subplots(figsize=(8, 4.2))
    colors = ["tab:gray" if b else "tab:blue" for b in at_bound]
    ax.bar(range(len(l2)), l2, color=colors)
    ax.axhline(l2[0], color="k", lw=0.8, ls=":", label="SOF-PD, defaults")
    ax.axhline(0.1712, color="r", lw=0.8, ls="--", label="Table 6 PD")
    ax.axhline(0.0682, color="g", lw=0.8, ls="--", label="fixed PD (1100, 15), 864 N m at t=0")
    ax.set_xticks(range(len(l2)), labels, rotation=70, fontsize=7)
    ax.set_ylabel("L2 0-20 s [rad]")
    ax.set_title(
        "SOF-PD sensitivity to the unprinted constants\n"
        "grey: both P gains end at k_pu = 1100; blue: a gain settles inside the range"
    )
    ax.legend(fontsize=7)
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(Path(out))


if __name__ == "__main__":
    main(*sys.argv[1:])
