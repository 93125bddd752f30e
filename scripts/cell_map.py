"""Print each controller's grid as text: '#' success, letters for failure reasons."""
import json
import pathlib
import sys

import pandas as pd

out = pathlib.Path(sys.argv[1])
summary = json.loads((out / "summary.json").read_text())
path = out / summary["results"]
df = pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)
code = {"success": "#", "missed": "m", "knocked_over": "k", "dropped": "d", "timed_out": "t",
        "unstable": "u"}
xs = sorted(df.dx_mm.unique())[::-1]
ys = sorted(df.dy_mm.unique())
for name, sub in df.groupby("controller", sort=False):
  print(f"\n{name}: {summary['controllers'][name]['cells']} cells  (rows dx from +{xs[0]:g} down, "
        f"cols dy from {ys[0]:g}; regrasps mean {sub.regrasps.mean():.2f})")
  first = sub[sub.seed == sub.seed.min()].set_index(["dx_mm", "dy_mm"])
  for x in xs:
    print(f"{x:7.1f} " + " ".join(code[first.loc[(x, y), "reason"]] for y in ys))
print(json.dumps(summary["controllers"], indent=1))
