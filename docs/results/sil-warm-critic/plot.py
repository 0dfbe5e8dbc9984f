"""The held-out metric and the test return of every diagnostic run against its iteration.

python docs/results/sil-warm-critic/plot.py    # writes held-out-metric.png beside it
"""

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

here = Path(__file__).resolve().parent
start = json.loads((here / "start-policy-evaluation.json").read_text())
fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 7), sharex=True, layout="constrained")
styles = {
    "fixed": ("k", "fixed cost"),
    "lr0": ("tab:gray", "critic lr 0"),
    "lr2e-4": ("tab:blue", "critic lr 2e-4"),
    "lr5e-4": ("tab:red", "critic lr 5e-4"),
}
for run in sorted((here / "runs").iterdir()):
    if not (run / "evaluation.json").is_file():
        continue
    kind, seed = run.name.rsplit("-seed", 1)
    kind, small_steps = kind.removesuffix("-kl0.01"), kind.endswith("-kl0.01")
    colour, label = styles[kind]
    label += ", max KL 0.01" if small_steps else ""
    points = [(-1, start)]
    for snap in sorted((run / "snapshots").glob("iter_*.json")):
        points.append((int(snap.stem.split("_")[1]), json.loads(snap.read_text())))
    final = json.loads((run / "evaluation.json").read_text())
    points.append((int(final["iteration"]), final))
    x = [p[0] + 1 for p in points]
    line = ":" if small_steps else ("-" if seed == "0" else "--")
    top.plot(x, [p[1]["sinkhorn_mean"] for p in points], line, color=colour, marker=".",
             label=f"{label}, seed {seed}")  # fmt: skip
    bottom.plot(x, [p[1]["return_mean"] for p in points], line, color=colour, marker=".")
floor = json.loads(
    (here.parents[2] / "occmatch_train/data/hopper-v5/metric-floor-heldout.json").read_text()
)
top.axhline(floor["sinkhorn_mean"], color="green", lw=1, label="expert's held-out floor")
top.set_ylabel("held-out Sinkhorn metric (50 test episodes)")
top.legend(fontsize=8, ncol=2)
bottom.axhline(floor["return_mean"], color="green", lw=1)
bottom.set_ylabel("test return")
bottom.set_xlabel("TRPO iterations of SIL from the near-expert start (about 16,000 steps each)")
fig.suptitle("SIL from a near-expert policy, Hopper-v5, 4 trajectories, tuning seeds 0 and 1")
fig.savefig(here / "held-out-metric.png", dpi=110)
