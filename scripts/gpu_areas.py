"""The areas of the sweeps ``scripts/gpu_bench.sh OUT targets`` ran, side by side: each run's
cells and 95 % interval per controller, its wall time, and whether each run's areas fall inside
the intervals of the first (the fast-kernel cold run) and of the C engine's.

  python scripts/gpu_areas.py OUT/targets
"""

import json
import pathlib
import sys


def main(folder: str) -> int:
  runs = {p.stem: json.loads(p.read_text()) for p in sorted(pathlib.Path(folder).glob("*.json"))}
  runs = {k: v for k, v in runs.items() if "controllers" in v}  # the sweeps' summaries only
  if not runs:
    print("no sweep summaries in", folder)
    return 1
  refs = [k for k in ("mjx_cold", "c") if k in runs]
  for name, s in runs.items():
    prov = s.get("provenance", {})
    cells = {c: v["cells"] for c, v in s["controllers"].items()}
    line = [f"{name}: cells {cells}, sweep {prov.get('wall_s')} s, batch "
            f"{prov.get('batch_size')}, deterministic GPU kernels "
            f"{prov.get('gpu_deterministic_ops')}, NaN reruns {prov.get('nan_reruns')}"]
    for ref in refs:
      if ref == name:
        continue
      inside = {c: (runs[ref]["controllers"][c]["area_ci_mm2"][0] <= v["area_mm2"]
                    <= runs[ref]["controllers"][c]["area_ci_mm2"][1])
                for c, v in s["controllers"].items() if c in runs[ref]["controllers"]}
      line.append(f"  inside {ref}'s intervals: {inside}")
    print("\n".join(line))
  return 0


if __name__ == "__main__":
  sys.exit(main(sys.argv[1]))
