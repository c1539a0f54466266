"""`python -m jaxform.plot RUN [RUN ...]`: training curves, mean +- std over seeds.

Formation error, goals per episode, collisions and the filter-deviation penalty against
environment steps (the paper's figures filter and mpc_rews); writes RUN/curves.png.
"""

from __future__ import annotations

import csv
import glob
import os
import sys
import warnings

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from .config import ArgumentParser  # noqa: E402

PANELS = (("formation_error", "average formation error (m)"), ("goals_per_episode", "goals per episode"),
          ("collisions", "collisions"), ("deviation_penalty", "filter-deviation penalty"))


def read_seeds(run_dir: str):
    """{column: (seeds, rows)} from metrics_seed*.csv, truncated to the shortest seed."""
    files = sorted(glob.glob(os.path.join(run_dir, "metrics_seed*.csv")))
    if not files:
        raise FileNotFoundError(f"no metrics_seed*.csv in {run_dir}")
    tables = []
    for f in files:
        with open(f) as fh:
            rows = list(csv.DictReader(fh))
        tables.append({k: np.array([float(r[k]) for r in rows]) for k in rows[0]})
    n = min(len(t["iteration"]) for t in tables)
    return {k: np.stack([t[k][:n] for t in tables]) for k in tables[0]}


def smooth(y: np.ndarray, w: int) -> np.ndarray:
    """Moving average that skips NaNs (segments with no finished episode)."""
    w = max(1, min(w, len(y)))  # "same" would return max(len(y), w) points
    ok = np.isfinite(y)
    num = np.convolve(np.where(ok, y, 0.0), np.ones(w), "same")
    den = np.convolve(ok.astype(float), np.ones(w), "same")
    return np.where(den > 0, num / np.maximum(den, 1), np.nan)


def plot(run_dirs, out: str, window: int = 5) -> str:
    fig, axes = plt.subplots(1, len(PANELS), figsize=(4 * len(PANELS), 3.2))
    for run in run_dirs:
        m = read_seeds(run)
        x = m["env_steps"][0] / 1e6
        for ax, (col, title) in zip(axes, PANELS):
            ys = np.stack([smooth(y, window) for y in m[col]])
            with warnings.catch_warnings():  # rows without a finished episode are NaN: gaps in the curve
                warnings.simplefilter("ignore", RuntimeWarning)
                mu, sd = np.nanmean(ys, 0), np.nanstd(ys, 0)
            ax.plot(x, mu, label=os.path.basename(os.path.normpath(run)))
            ax.fill_between(x, mu - sd, mu + sd, alpha=0.25)
            ax.set_title(title, fontsize=9)
            ax.set_xlabel("environment steps (millions)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def main(argv=None) -> int:
    ap = ArgumentParser(prog="python -m jaxform.plot", description=__doc__)
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--out", default=None, help="PNG path (default RUN/curves.png)")
    args = ap.parse_args(argv)
    try:
        out = plot(args.runs, args.out or os.path.join(args.runs[0], "curves.png"))
    except FileNotFoundError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"results: {os.path.abspath(out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
